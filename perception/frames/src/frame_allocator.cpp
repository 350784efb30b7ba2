#include "scenekb/perception/frames/frame_allocator.h"

#include <cstdlib>  // defines __GLIBC__ (features.h) for the check below

#if defined(__GLIBC__)
#include <malloc.h>
#endif

namespace scenekb::perception {

bool ConfigureAllocatorForFrames() {
#if defined(__GLIBC__)
  constexpr int kMmapThreshold = 16 << 20;   // blocks below this stay in the heap
  constexpr int kTrimThreshold = 128 << 20;  // freed heap kept before returning it
  const bool mmap_ok = mallopt(M_MMAP_THRESHOLD, kMmapThreshold) == 1;
  const bool trim_ok = mallopt(M_TRIM_THRESHOLD, kTrimThreshold) == 1;
  return mmap_ok && trim_ok;
#else
  return false;
#endif
}

}  // namespace scenekb::perception
