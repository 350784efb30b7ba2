#include "scenekb/perception/frames/png_decode.h"

#include <fmt/format.h>
#include <libdeflate.h>

#include <cstring>
#include <memory>
#include <string_view>
#include <vector>

namespace scenekb::perception {
namespace {

constexpr uint8_t kSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
// Larger images are left to OpenCV (and its own limits).
constexpr uint64_t kMaxPixels = uint64_t{1} << 28;

uint32_t Be32(const uint8_t* p) {
  return (uint32_t{p[0]} << 24) | (uint32_t{p[1]} << 16) | (uint32_t{p[2]} << 8) | p[3];
}

struct DecompressorDeleter {
  void operator()(libdeflate_decompressor* d) const { libdeflate_free_decompressor(d); }
};

// One decompressor and inflate buffer per thread (a frame reader decodes
// frame after frame: no allocation, no page faults after the first).
libdeflate_decompressor* ThreadDecompressor() {
  thread_local std::unique_ptr<libdeflate_decompressor, DecompressorDeleter> d(
      libdeflate_alloc_decompressor());
  return d.get();
}

inline uint8_t Paeth(int a, int b, int c) {
  const int pa = std::abs(b - c), pb = std::abs(a - c), pc = std::abs(a + b - 2 * c);
  return static_cast<uint8_t>((pa <= pb && pa <= pc) ? a : (pb <= pc ? b : c));
}

// Undoes one row's filter in place. `row` holds n filtered bytes, `prev` the
// row above unfiltered (nullptr for the first row). BPP = bytes per pixel, a
// template argument so the inner loops unroll.
template <size_t BPP>
bool UnfilterRow(uint8_t type, uint8_t* row, const uint8_t* prev, size_t n) {
  switch (type) {
    case 0:
      return true;
    case 1:
      for (size_t i = BPP; i < n; ++i) row[i] = static_cast<uint8_t>(row[i] + row[i - BPP]);
      return true;
    case 2:
      if (prev) {
        for (size_t i = 0; i < n; ++i) row[i] = static_cast<uint8_t>(row[i] + prev[i]);
      }
      return true;
    case 3:
      if (prev) {
        for (size_t i = 0; i < BPP; ++i) row[i] = static_cast<uint8_t>(row[i] + (prev[i] >> 1));
        for (size_t i = BPP; i < n; ++i)
          row[i] = static_cast<uint8_t>(row[i] + ((row[i - BPP] + prev[i]) >> 1));
      } else {
        for (size_t i = BPP; i < n; ++i) row[i] = static_cast<uint8_t>(row[i] + (row[i - BPP] >> 1));
      }
      return true;
    case 4:
      if (prev) {  // the first pixel: left and up-left are 0, Paeth picks up
        for (size_t i = 0; i < BPP; ++i) row[i] = static_cast<uint8_t>(row[i] + prev[i]);
        for (size_t i = BPP; i < n; ++i)
          row[i] = static_cast<uint8_t>(row[i] + Paeth(row[i - BPP], prev[i], prev[i - BPP]));
      } else {  // no row above: Paeth is the left neighbour (Sub)
        for (size_t i = BPP; i < n; ++i) row[i] = static_cast<uint8_t>(row[i] + row[i - BPP]);
      }
      return true;
    default:
      return false;
  }
}

bool UnfilterRow(size_t bpp, uint8_t type, uint8_t* row, const uint8_t* prev, size_t n) {
  switch (bpp) {
    case 1: return UnfilterRow<1>(type, row, prev, n);
    case 2: return UnfilterRow<2>(type, row, prev, n);
    case 3: return UnfilterRow<3>(type, row, prev, n);
    default: return UnfilterRow<4>(type, row, prev, n);
  }
}

// One unfiltered PNG row into a cv::Mat row: RGB(A) to BGR(A), big-endian
// 16-bit samples to host order.
void ConvertRow(const uint8_t* in, uint8_t* out, int width, int channels, int bytes_per_sample) {
  if (bytes_per_sample == 2) {
    uint16_t* o = reinterpret_cast<uint16_t*>(out);
    for (int x = 0; x < width; ++x) {
      o[x] = static_cast<uint16_t>((uint16_t{in[2 * x]} << 8) | in[2 * x + 1]);
    }
  } else if (channels == 3) {
    for (int x = 0; x < width; ++x, in += 3, out += 3) {
      out[0] = in[2];
      out[1] = in[1];
      out[2] = in[0];
    }
  } else if (channels == 4) {
    for (int x = 0; x < width; ++x, in += 4, out += 4) {
      out[0] = in[2];
      out[1] = in[1];
      out[2] = in[0];
      out[3] = in[3];
    }
  } else {
    std::memcpy(out, in, static_cast<size_t>(width));
  }
}

}  // namespace

std::optional<Result<cv::Mat>> DecodePng(const uint8_t* data, size_t size) {
  if (size < 8 || std::memcmp(data, kSignature, 8) != 0) return std::nullopt;
  auto corrupt = [](const std::string& why) -> std::optional<Result<cv::Mat>> {
    return Result<cv::Mat>(Status::Corrupt("PNG: " + why));
  };

  uint32_t width = 0, height = 0;
  int channels = 0, bytes_per_sample = 0;
  bool have_header = false, have_end = false;
  thread_local std::vector<uint8_t> idat;
  idat.clear();
  idat.reserve(size);
  size_t pos = 8;
  while (pos < size && !have_end) {
    if (size - pos < 12) return corrupt("truncated chunk");
    const uint32_t len = Be32(data + pos);
    const uint8_t* type = data + pos + 4;
    if (len > size - pos - 12) return corrupt(fmt::format("truncated chunk at byte {}", pos));
    const uint8_t* body = data + pos + 8;
    const uint32_t crc = Be32(body + len);
    if (libdeflate_crc32(0, type, len + 4) != crc) {
      // The type is 4 bytes, not a C string: a precision would still make fmt
      // look for its end past them.
      return corrupt(fmt::format("CRC mismatch in chunk {} at byte {}",
                                 std::string_view(reinterpret_cast<const char*>(type), 4), pos));
    }
    if (!have_header) {
      if (std::memcmp(type, "IHDR", 4) != 0 || len != 13) return corrupt("IHDR is not first");
      width = Be32(body);
      height = Be32(body + 4);
      const uint8_t depth = body[8], color = body[9];
      if (width == 0 || height == 0) return corrupt("zero width or height");
      if (body[10] != 0 || body[11] != 0) return corrupt("unknown compression or filter method");
      if (body[12] != 0) return std::nullopt;  // interlaced: OpenCV
      if (uint64_t{width} * height > kMaxPixels) return std::nullopt;
      if (color == 0 && (depth == 8 || depth == 16)) {
        channels = 1;
      } else if (color == 2 && depth == 8) {
        channels = 3;
      } else if (color == 6 && depth == 8) {
        channels = 4;
      } else {
        return std::nullopt;  // palette, 16-bit color, gray + alpha, < 8 bits
      }
      bytes_per_sample = depth / 8;
      have_header = true;
    } else if (std::memcmp(type, "IDAT", 4) == 0) {
      idat.insert(idat.end(), body, body + len);
    } else if (std::memcmp(type, "IEND", 4) == 0) {
      have_end = true;
    } else if (std::memcmp(type, "tRNS", 4) == 0 || std::memcmp(type, "PLTE", 4) == 0) {
      return std::nullopt;  // transparency or palette: OpenCV decides how to expand it
    } else if (!(type[0] & 0x20)) {
      // An unknown critical chunk (uppercase first letter) must not be skipped.
      return corrupt(fmt::format("unknown critical chunk {}",
                                 std::string_view(reinterpret_cast<const char*>(type), 4)));
    }
    pos += 12 + size_t{len};
  }
  if (!have_header) return corrupt("no IHDR");
  if (idat.empty()) return corrupt("no image data");

  const size_t bpp = static_cast<size_t>(channels * bytes_per_sample);
  const size_t row_bytes = bpp * width;
  const size_t raw_size = (row_bytes + 1) * height;
  thread_local std::vector<uint8_t> raw;
  raw.resize(raw_size);
  size_t got = 0;
  const libdeflate_result r = libdeflate_zlib_decompress(
      ThreadDecompressor(), idat.data(), idat.size(), raw.data(), raw_size, &got);
  if (r != LIBDEFLATE_SUCCESS) {
    return corrupt(r == LIBDEFLATE_INSUFFICIENT_SPACE ? "more image data than the size says"
                                                      : "damaged image data (zlib stream)");
  }
  if (got != raw_size) {
    return corrupt(fmt::format("image data is {} bytes, expected {} (truncated?)", got, raw_size));
  }

  cv::Mat m(static_cast<int>(height), static_cast<int>(width),
            CV_MAKETYPE(bytes_per_sample == 2 ? CV_16U : CV_8U, channels));
  for (uint32_t y = 0; y < height; ++y) {
    uint8_t* row = raw.data() + y * (row_bytes + 1);
    const uint8_t* prev = y ? row - row_bytes : nullptr;  // the unfiltered row above
    if (!UnfilterRow(bpp, row[0], row + 1, prev, row_bytes)) {
      return corrupt(fmt::format("unknown row filter {} in row {}", int{row[0]}, y));
    }
    ConvertRow(row + 1, m.ptr<uint8_t>(static_cast<int>(y)), static_cast<int>(width), channels,
               bytes_per_sample);
  }
  return Result<cv::Mat>(std::move(m));
}

}  // namespace scenekb::perception
