// cv::linemod::ColorGradient's quantized orientations, computed as OpenCV 4.6
// computes them (GaussianBlur, Sobel, phase and pyrDown are OpenCV's own
// calls) but with its per-pixel loops (the strongest channel, the 3 x 3
// orientation vote) written with vector instructions. See
// linemod_internal.h: QuantizeColorGradient.
#include <cstdint>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/core/hal/intrin.hpp>
#include <opencv2/imgproc.hpp>

#include "linemod_internal.h"

namespace scenekb::perception::linemod_internal {
namespace {

// Per pixel, the x and y derivatives (as float) of the channel whose squared
// magnitude is largest (the first of equals, as linemod picks it), and
// whether that magnitude is above `threshold_sq`.
void StrongestChannel(const cv::Mat& sx, const cv::Mat& sy, float threshold_sq, cv::Mat* dx,
                      cv::Mat* dy, cv::Mat* strong) {
  const int rows = sx.rows, cols = sx.cols;
  dx->create(rows, cols, CV_32FC1);
  dy->create(rows, cols, CV_32FC1);
  strong->create(rows, cols, CV_8UC1);
  for (int r = 0; r < rows; ++r) {
    const int16_t* px = sx.ptr<int16_t>(r);
    const int16_t* py = sy.ptr<int16_t>(r);
    float* ox = dx->ptr<float>(r);
    float* oy = dy->ptr<float>(r);
    uint8_t* os = strong->ptr<uint8_t>(r);
    int c = 0;
#if CV_SIMD128
    const cv::v_float32x4 thr = cv::v_setall_f32(threshold_sq);
    for (; c + 8 <= cols; c += 8) {
      cv::v_int16x8 x[3], y[3];
      cv::v_load_deinterleave(px + 3 * c, x[0], x[1], x[2]);
      cv::v_load_deinterleave(py + 3 * c, y[0], y[1], y[2]);
      // Squared magnitudes per channel, low and high four pixels.
      cv::v_int32x4 xl[3], xh[3], yl[3], yh[3], ml[3], mh[3];
      for (int k = 0; k < 3; ++k) {
        cv::v_expand(x[k], xl[k], xh[k]);
        cv::v_expand(y[k], yl[k], yh[k]);
        ml[k] = xl[k] * xl[k] + yl[k] * yl[k];
        mh[k] = xh[k] * xh[k] + yh[k] * yh[k];
      }
      auto pick = [&](const cv::v_int32x4* m, const cv::v_int32x4* gx, const cv::v_int32x4* gy,
                      cv::v_int32x4* bx, cv::v_int32x4* by, cv::v_int32x4* bm) {
        const cv::v_int32x4 first = (m[0] >= m[1]) & (m[0] >= m[2]);
        const cv::v_int32x4 second = (m[1] >= m[0]) & (m[1] >= m[2]);
        *bx = cv::v_select(first, gx[0], cv::v_select(second, gx[1], gx[2]));
        *by = cv::v_select(first, gy[0], cv::v_select(second, gy[1], gy[2]));
        *bm = cv::v_select(first, m[0], cv::v_select(second, m[1], m[2]));
      };
      cv::v_int32x4 bxl, byl, bml, bxh, byh, bmh;
      pick(ml, xl, yl, &bxl, &byl, &bml);
      pick(mh, xh, yh, &bxh, &byh, &bmh);
      cv::v_store(ox + c, cv::v_cvt_f32(bxl));
      cv::v_store(ox + c + 4, cv::v_cvt_f32(bxh));
      cv::v_store(oy + c, cv::v_cvt_f32(byl));
      cv::v_store(oy + c + 4, cv::v_cvt_f32(byh));
      const cv::v_int32x4 sl = cv::v_reinterpret_as_s32(cv::v_cvt_f32(bml) > thr);
      const cv::v_int32x4 sh = cv::v_reinterpret_as_s32(cv::v_cvt_f32(bmh) > thr);
      const cv::v_int16x8 s16 = cv::v_pack(sl, sh);
      const cv::v_int8x16 s8 = cv::v_pack(s16, s16);
      cv::v_store_low(reinterpret_cast<int8_t*>(os + c), s8);
    }
#endif
    for (; c < cols; ++c) {
      const int i = 3 * c;
      const int m1 = px[i] * px[i] + py[i] * py[i];
      const int m2 = px[i + 1] * px[i + 1] + py[i + 1] * py[i + 1];
      const int m3 = px[i + 2] * px[i + 2] + py[i + 2] * py[i + 2];
      int k = 2, m = m3;
      if (m1 >= m2 && m1 >= m3)
        k = 0, m = m1;
      else if (m2 >= m1 && m2 >= m3)
        k = 1, m = m2;
      ox[c] = px[i + k];
      oy[c] = py[i + k];
      os[c] = static_cast<float>(m) > threshold_sq ? 0xff : 0;
    }
  }
}

// linemod's hysteresisGradient: orientations in 16 bins folded to 8 (the
// image's outer rows and columns count as orientation 0); a strong pixel,
// not on the image's border, keeps the orientation that at least 5 of its
// 3 x 3 neighbourhood share (1 << label), every other pixel 0.
cv::Mat Hysteresis(const cv::Mat& angle, const cv::Mat& strong) {
  cv::Mat q;
  angle.convertTo(q, CV_8U, 16.0 / 360.0);
  const int rows = q.rows, cols = q.cols;
  cv::Mat out = cv::Mat::zeros(rows, cols, CV_8UC1);
  if (rows < 3 || cols < 3) return out;
  q.row(0).setTo(0);
  q.row(rows - 1).setTo(0);
  q.col(0).setTo(0);
  q.col(cols - 1).setTo(0);
  for (int r = 1; r < rows - 1; ++r) {
    uint8_t* p = q.ptr<uint8_t>(r);
    for (int c = 1; c < cols - 1; ++c) p[c] &= 7;
  }
  for (int r = 1; r < rows - 1; ++r) {
    const uint8_t* a = q.ptr<uint8_t>(r - 1);
    const uint8_t* b = q.ptr<uint8_t>(r);
    const uint8_t* d = q.ptr<uint8_t>(r + 1);
    const uint8_t* s = strong.ptr<uint8_t>(r);
    uint8_t* o = out.ptr<uint8_t>(r);
    int c = 1;
#if CV_SIMD128
    const cv::v_uint8x16 five = cv::v_setall_u8(5), one = cv::v_setall_u8(1);
    for (; c + 16 <= cols - 1; c += 16) {
      const cv::v_uint8x16 n[9] = {cv::v_load(a + c - 1), cv::v_load(a + c), cv::v_load(a + c + 1),
                                   cv::v_load(b + c - 1), cv::v_load(b + c), cv::v_load(b + c + 1),
                                   cv::v_load(d + c - 1), cv::v_load(d + c), cv::v_load(d + c + 1)};
      cv::v_uint8x16 res = cv::v_setzero_u8();
      for (int l = 0; l < 8; ++l) {
        const cv::v_uint8x16 label = cv::v_setall_u8(static_cast<uint8_t>(l));
        cv::v_uint8x16 count = cv::v_setzero_u8();
        for (const cv::v_uint8x16& v : n) count += (v == label) & one;
        res |= (count >= five) & cv::v_setall_u8(static_cast<uint8_t>(1 << l));
      }
      cv::v_store(o + c, res & cv::v_load(s + c));
    }
#endif
    for (; c < cols - 1; ++c) {
      if (!s[c]) continue;
      int histogram[8] = {0, 0, 0, 0, 0, 0, 0, 0};
      for (int k = -1; k <= 1; ++k) ++histogram[a[c + k]], ++histogram[b[c + k]], ++histogram[d[c + k]];
      // At most one label can have 5 of 9 votes.
      for (int l = 0; l < 8; ++l)
        if (histogram[l] >= 5) o[c] = static_cast<uint8_t>(1 << l);
    }
  }
  return out;
}

// linemod's quantizedOrientations for one level.
cv::Mat Orientations(const cv::Mat& src, float threshold) {
  cv::Mat smoothed, sx, sy, dx, dy, strong, angle;
  cv::GaussianBlur(src, smoothed, cv::Size(7, 7), 0, 0, cv::BORDER_REPLICATE);
  cv::Sobel(smoothed, sx, CV_16S, 1, 0, 3, 1.0, 0.0, cv::BORDER_REPLICATE);
  cv::Sobel(smoothed, sy, CV_16S, 0, 1, 3, 1.0, 0.0, cv::BORDER_REPLICATE);
  StrongestChannel(sx, sy, threshold * threshold, &dx, &dy, &strong);
  cv::phase(dx, dy, angle, true);
  return Hysteresis(angle, strong);
}

}  // namespace

std::vector<cv::Mat> QuantizeColorGradient(const cv::Mat& color, const cv::Mat& mask,
                                           float weak_threshold, int levels) {
  std::vector<cv::Mat> out;
  cv::Mat src = color, m = mask;
  for (int l = 0; l < levels; ++l) {
    if (l > 0) {
      // ColorGradientPyramid::pyrDown.
      const cv::Size size(src.cols / 2, src.rows / 2);
      cv::Mat next;
      cv::pyrDown(src, next, size);
      src = next;
      if (!m.empty()) {
        cv::Mat next_mask;
        cv::resize(m, next_mask, size, 0.0, 0.0, cv::INTER_NEAREST);
        m = next_mask;
      }
    }
    const cv::Mat angle = Orientations(src, weak_threshold);
    // ColorGradientPyramid::quantize: zero outside the mask.
    cv::Mat q = cv::Mat::zeros(angle.size(), CV_8UC1);
    angle.copyTo(q, m);
    out.push_back(q);
  }
  return out;
}

}  // namespace scenekb::perception::linemod_internal
