// A fast PNG decoder for the forms RGB-D recordings use: 8-bit gray, RGB and
// RGBA, and 16-bit gray (depth), not interlaced. libdeflate inflates the
// image data (about twice zlib's speed, and inflating is most of decoding a
// noisy 640x480 frame: ~7 of ~9 ms for a TUM-style color + depth pair), the
// row filters are undone in one pass, chunk CRCs and the zlib checksum are
// checked. The result equals cv::imread(path, cv::IMREAD_UNCHANGED): BGR(A)
// channel order, 16-bit samples in host byte order.
//
// Other forms (palette, 16-bit color, gray + alpha, bit depths below 8,
// interlaced, transparency chunks) are not decoded here: DecodePng returns
// nullopt and the caller uses OpenCV.
#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <opencv2/core/mat.hpp>

#include "scenekb/status.h"

namespace scenekb::perception {

// Decodes the bytes of a PNG file. nullopt: not PNG, or a form left to
// OpenCV. A Corrupt status for a PNG that is damaged or truncated (bad
// chunk, CRC, zlib stream, filter type or data size).
std::optional<Result<cv::Mat>> DecodePng(const uint8_t* data, size_t size);

}  // namespace scenekb::perception
