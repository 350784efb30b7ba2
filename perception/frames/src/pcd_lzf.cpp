// LZF decompression for binary_compressed PCD data (see pcd_internal.h).
//
// The format (liblzf, as PCL writes it), one token after another:
//   000LLLLL                     literal run: the next L+1 bytes
//   LLLooooo [LLLLLLLL] oooooooo back reference: len = LLL (+ the extra byte
//                                when LLL = 7); copy len+2 bytes from
//                                (ooooo·256 + oooooooo + 1) bytes back
// pcl::lzfDecompress copies these byte by byte, and which kind of token
// comes next is a coin toss for the branch predictor (a mOSD capture: 620k
// tokens of 10 bytes on average). Here, away from the buffers' ends, a token
// of up to 32 bytes that is a literal or references at least 8 bytes back is
// decoded without a data-dependent branch (selects) and copied as four
// 8-byte blocks in order (writing up to 31 bytes past the token, which later
// tokens overwrite; no block reads a byte this token has yet to write).
// Other references (runs of a short period, long ones) go through
// CopyReference, the last bytes through DecodeToken, which checks every
// bound as pcl::lzfDecompress does. Same bytes and the same failures as
// pcl::lzfDecompress for every input.
#include <pcl/io/lzf.h>

#include <cstdint>
#include <cstring>

#include "pcd_internal.h"

namespace scenekb::perception::internal {
namespace {

// Copies the back reference of `len` bytes from `off` bytes back to `op`
// (off <= bytes written so far, len <= room = bytes left in the output).
inline void CopyReference(uint8_t* op, size_t off, size_t len, size_t room) {
  const uint8_t* ref = op - off;
  if (off >= 8 && room >= len + 16) {
    size_t k = 0;
    do {
      std::memcpy(op + k, ref + k, 8);
      std::memcpy(op + k + 8, ref + k + 8, 8);
      k += 16;
    } while (k < len);
  } else if ((off == 4 || off == 1) && room >= len + 16) {
    // A run of a 4-byte value (NaN coordinates) or of one byte.
    uint64_t pattern;
    if (off == 4) {
      uint32_t v;
      std::memcpy(&v, ref, 4);
      pattern = v * 0x0000000100000001ull;
    } else {
      pattern = *ref * 0x0101010101010101ull;
    }
    size_t k = 0;
    do {
      std::memcpy(op + k, &pattern, 8);
      std::memcpy(op + k + 8, &pattern, 8);
      k += 16;
    } while (k < len);
  } else {
    for (size_t k = 0; k < len; ++k) op[k] = ref[k];
  }
}

// Decodes the token at *ip; false on damaged input or output overflow.
inline bool DecodeToken(const uint8_t*& ip, const uint8_t* in_end, uint8_t*& op, uint8_t* const out,
                        uint8_t* const out_end) {
  const size_t ctrl = *ip++;
  if (ctrl < 32) {  // literal run
    const size_t len = ctrl + 1;
    if (len > static_cast<size_t>(out_end - op) || len > static_cast<size_t>(in_end - ip)) {
      return false;
    }
    std::memcpy(op, ip, len);
    op += len;
    ip += len;
    return true;
  }
  size_t len = ctrl >> 5;  // back reference
  if (ip >= in_end) return false;
  if (len == 7) {
    len += *ip++;
    if (ip >= in_end) return false;
  }
  const size_t off = ((ctrl & 0x1f) << 8) + *ip++ + 1;
  len += 2;
  const size_t room = static_cast<size_t>(out_end - op);
  if (len > room || off > static_cast<size_t>(op - out)) return false;
  CopyReference(op, off, len, room);
  op += len;
  return true;
}

}  // namespace

size_t LzfDecompress(const uint8_t* in, size_t in_len, uint8_t* out, size_t out_len) {
  if (in_len == 0) return 0;  // (pcl::lzfDecompress reads one byte even then)
  const uint8_t* ip = in;
  const uint8_t* const in_end = in + in_len;
  uint8_t* op = out;
  uint8_t* const out_end = out + out_len;
  // A token reads at most 34 bytes of input (a 32-byte literal run) and the
  // block copy writes 32 bytes.
  while (in_end - ip >= 36 && out_end - op >= 40) {
    const size_t ctrl = ip[0], b1 = ip[1], b2 = ip[2];
    // All-ones for a literal run, else zero: selects without branches.
    const size_t lit = static_cast<size_t>(0) - static_cast<size_t>(ctrl < 32);
    const size_t lf = ctrl >> 5;
    const size_t long_ref = static_cast<size_t>(0) - static_cast<size_t>(lf == 7);
    const size_t off = ((ctrl & 0x1f) << 8) + ((b2 & long_ref) | (b1 & ~long_ref)) + 1;
    const size_t ref_len = (((7 + b1) & long_ref) | (lf & ~long_ref)) + 2;
    const size_t len = ((ctrl + 1) & lit) | (ref_len & ~lit);
    const size_t pos = static_cast<size_t>(op - out);
    const bool simple = ((lit != 0) | ((off >= 8) & (off <= pos))) & (len <= 32);
    if (!simple) [[unlikely]] {
      // A back reference (literals are simple here): short period or long.
      const size_t room = static_cast<size_t>(out_end - op);
      if (off > pos || len > room) return 0;
      CopyReference(op, off, len, room);
      op += len;
      ip += 2 - long_ref;  // 2, or 3 for a long reference
      continue;
    }
    const uintptr_t from = (reinterpret_cast<uintptr_t>(ip + 1) & lit) |
                           ((reinterpret_cast<uintptr_t>(op) - off) & ~lit);
    const uint8_t* src = reinterpret_cast<const uint8_t*>(from);
    std::memcpy(op, src, 8);
    std::memcpy(op + 8, src + 8, 8);
    std::memcpy(op + 16, src + 16, 8);
    std::memcpy(op + 24, src + 24, 8);
    op += len;
    ip += ((ctrl + 2) & lit) | ((2 - long_ref) & ~lit);  // 2, or 3 for a long reference
  }
  while (ip < in_end) {
    if (!DecodeToken(ip, in_end, op, out, out_end)) return 0;
  }
  return static_cast<size_t>(op - out);
}

size_t PclLzfDecompress(const uint8_t* in, size_t in_len, uint8_t* out, size_t out_len) {
  return pcl::lzfDecompress(in, static_cast<unsigned int>(in_len), out,
                            static_cast<unsigned int>(out_len));
}

size_t PclLzfCompress(const uint8_t* in, size_t in_len, uint8_t* out, size_t out_len) {
  return pcl::lzfCompress(in, static_cast<unsigned int>(in_len), out,
                          static_cast<unsigned int>(out_len));
}

}  // namespace scenekb::perception::internal
