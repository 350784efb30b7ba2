// Internal to pcd_io.cpp and its tests/benchmark: the two ways ReadPcdFrame
// reads a PCD's data, so the fast one can be checked against PCL's.
//
// kGeneric: the data read into a point-major PCLPointCloud2 (DATA ascii and
// binary by pcd_io.cpp itself; binary_compressed with "_" padding by
// pcl::PCDReader::read, after the header and LZF sizes were checked), then
// every field of every point through a generic numeric conversion. Handles
// every layout PCL writes (DATA ascii, "_" padding fields, odd SIZE/TYPE pairs).
// kBinary / kCompressed: DATA binary (point-major) or binary_compressed (LZF,
// field-major) read straight from the file bytes, fields read in place with
// tight loops. Used when every field has a known type, COUNT >= 1, the
// offsets are the running sums of SIZE·COUNT (what PCL writes) and, when
// compressed, no field is "_" padding.
// Both give bit-identical PcdFrames and the same error Statuses.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "scenekb/perception/frames/pcd_io.h"

namespace scenekb::perception::internal {

enum class PcdReadPath { kNone, kGeneric, kBinary, kCompressed };

// ReadPcdFrame with the fast paths allowed or not. `used` (optional) gets the
// path that read the data (kNone when the file failed before its data was read).
Result<PcdFrame> ReadPcdFrameVia(const std::string& path, bool allow_fast, PcdReadPath* used,
                                 const PcdReadOptions& options = {});

// The generic path only (the reference for the fast ones).
inline Result<PcdFrame> ReadPcdFrameGeneric(const std::string& path) {
  return ReadPcdFrameVia(path, /*allow_fast=*/false, nullptr);
}

// For the tests: an organized cloud written by pcl::PCDWriter. `fields` in
// order (type 'F', 'U' or 'I' with size 1, 2, 4 or 8; name "_" for padding),
// `data` point-major with the fields packed in that order. Fails with
// InvalidArgument on a bad spec or data size, IoError when PCL cannot write.
enum class PcdFormat { kAscii, kBinary, kBinaryCompressed };
struct PcdFieldSpec {
  std::string name;
  char type = 'F';
  uint32_t size = 4;
  uint32_t count = 1;
};
Status WritePclCloud(const std::string& path, const std::vector<PcdFieldSpec>& fields,
                     uint32_t width, uint32_t height, const std::vector<uint8_t>& data,
                     PcdFormat format);

// LZF decompression (pcd_lzf.cpp): the bytes of `in` decoded into `out`;
// returns the number of bytes written, 0 on damaged input or when `out` is
// too small. Same results as pcl::lzfDecompress for every input, faster
// (block copies). Never reads or writes outside the two buffers.
size_t LzfDecompress(const uint8_t* in, size_t in_len, uint8_t* out, size_t out_len);

// PCL's own lzfDecompress / lzfCompress, for the tests (same contract).
size_t PclLzfDecompress(const uint8_t* in, size_t in_len, uint8_t* out, size_t out_len);
size_t PclLzfCompress(const uint8_t* in, size_t in_len, uint8_t* out, size_t out_len);

}  // namespace scenekb::perception::internal
