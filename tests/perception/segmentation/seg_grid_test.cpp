// The segmenter's grid helpers that must give exactly what the plain
// computation gives: the rank selection (seg::ValuesAtRanks against
// std::nth_element), a cell's column and row (Grid::ColRow against the
// division) and the normals' window sums (seg::BoxSums4 against cv::boxFilter).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <random>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "seg_grid.h"

namespace scenekb::perception::seg {
namespace {

// The value std::nth_element puts at rank r of v.
float NthElement(std::vector<float> v, size_t r) {
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(r), v.end());
  return v[r];
}

// Values of the kinds the segmenter selects in (heights, support-frame
// coordinates) and orders that make a selection work hard: uniform, few
// distinct values, ascending, descending, all equal, a smooth profile.
std::vector<float> Values(std::mt19937& rng, size_t n, int kind) {
  std::vector<float> v(n);
  std::uniform_real_distribution<float> u(-1.5f, 1.5f);
  for (size_t i = 0; i < n; ++i) {
    switch (kind) {
      case 0: v[i] = u(rng); break;
      case 1: v[i] = static_cast<float>(rng() % 7) * 0.01f; break;
      case 2: v[i] = 0.001f * static_cast<float>(i); break;
      case 3: v[i] = 0.001f * static_cast<float>(n - i); break;
      case 4: v[i] = 0.25f; break;
      default: v[i] = std::sin(0.01f * static_cast<float>(i)) + 0.001f * static_cast<float>(rng() % 100); break;
    }
  }
  return v;
}

TEST(ValuesAtRanks, TheValuesNthElementPutsAtTheRanks) {
  std::mt19937 rng(11);
  for (int it = 0; it < 3000; ++it) {
    const size_t n = 1 + rng() % (it % 10 == 0 ? 40000 : 3000);
    const int kind = it % 6;
    const std::vector<float> v = Values(rng, n, kind);
    size_t lo = 0, hi = 0;
    switch (it % 4) {
      case 0: lo = n * 2 / 100, hi = n * 98 / 100; break;                 // the crease pieces' extents
      case 1: lo = n / 100, hi = std::min(n - 1, n * 99 / 100); break;    // the features' boxes
      case 2: lo = 0, hi = n * 98 / 100; break;                           // the splits' tops
      default: lo = rng() % n, hi = lo + rng() % (n - lo); break;         // anywhere
    }
    const std::vector<float> before = v;
    const auto [a, b] = ValuesAtRanks(v.data(), n, lo, hi);
    const float ea = NthElement(v, lo), eb = NthElement(v, hi);
    // (Bit for bit: these values hold no -0 to swap with +0.)
    ASSERT_EQ(std::memcmp(&a, &ea, sizeof a), 0) << "n " << n << " kind " << kind << " rank " << lo;
    ASSERT_EQ(std::memcmp(&b, &eb, sizeof b), 0) << "n " << n << " kind " << kind << " rank " << hi;
    ASSERT_EQ(v, before);  // (v left as it is)
  }
  EXPECT_EQ(ValuesAtRanks(nullptr, 0, 0, 0), std::make_pair(0.0f, 0.0f));
}

TEST(Grid, ColRowIsTheDivision) {
  // Widths of the subsampled grids (640 and 1280 pixels wide, steps 1 to 4)
  // and a few odd ones; every cell of a tall grid.
  for (int w : {1, 2, 3, 7, 80, 160, 213, 320, 427, 640, 1280, 2047}) {
    Grid g;
    g.w = w;
    g.h = std::max(1, (1 << 20) / w);
    for (int c = 0; c < g.w * g.h; ++c) {
      const auto [x, y] = g.ColRow(c);
      ASSERT_EQ(y, c / w) << "w " << w << " c " << c;
      ASSERT_EQ(x, c % w) << "w " << w << " c " << c;
    }
  }
  // The same Grid after its width changed (the divisor is taken again).
  Grid g;
  g.w = 320, g.h = 240;
  EXPECT_EQ(g.ColRow(321), std::make_pair(1, 1));
  g.w = 160, g.h = 120;
  EXPECT_EQ(g.ColRow(321), std::make_pair(1, 2));
}

// Values whose double sums round differently in another order: points at
// magnitudes from 1e-9 to 1e3 (either sign, -0 and 0 among them) and counts.
TEST(BoxSums4, IsBoxFilterBitForBit) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> mant(1.0f, 2.0f);
  const std::vector<std::pair<int, int>> sizes = {{1, 1}, {2, 3}, {3, 2}, {4, 5}, {5, 4}, {7, 9},
                                                  {17, 6}, {160, 120}, {320, 240}, {213, 7}};
  for (int radius : {1, 2, 3}) {
    for (const auto& [w, h] : sizes) {
      for (int draw = 0; draw < 4; ++draw) {
        std::vector<float> src(static_cast<size_t>(4) * w * h);
        for (size_t i = 0; i < src.size(); ++i) {
          const unsigned kind = rng() % 8;
          if (i % 4 == 3) {
            src[i] = (rng() % 3 == 0) ? 0.0f : 1.0f;
          } else if (kind == 0) {
            src[i] = (rng() % 2) ? 0.0f : -0.0f;
          } else {
            const int e = static_cast<int>(rng() % 40) - 30;
            src[i] = std::ldexp(mant(rng), e) * ((rng() % 2) ? 1.0f : -1.0f);
          }
        }
        std::vector<float> got(src.size(), 7.0f);
        BoxSums4(src.data(), w, h, radius, got.data());
        const cv::Mat in(h, w, CV_32FC4, src.data());
        cv::Mat want;
        cv::boxFilter(in, want, CV_32F, cv::Size(2 * radius + 1, 2 * radius + 1), cv::Point(-1, -1),
                      false, cv::BORDER_CONSTANT);
        ASSERT_TRUE(want.isContinuous());
        ASSERT_EQ(std::memcmp(got.data(), want.ptr<float>(0), got.size() * sizeof(float)), 0)
            << "radius " << radius << " size " << w << "x" << h << " draw " << draw;
      }
    }
  }
}

}  // namespace
}  // namespace scenekb::perception::seg
