// Allocator settings for processes that run the perception pipeline.
//
// One step allocates and frees several large buffers per 640x480 frame
// (point clouds, normals, masks, LINE-MOD response maps: 1-10 MB each). With
// glibc's defaults, blocks above the dynamic mmap threshold are mmap'ed and
// returned on free, so every frame takes fresh page faults and the kernel
// zeroes those pages again — on these VMs that was a third of the step
// (pipeline_step_bench, 10 models: 56 ms -> 33 ms per frame on one core).
// Keeping such blocks in the heap (mmap threshold 16 MB, trim threshold
// 128 MB) makes the steady state allocation-free for the kernel; the
// process holds on to at most ~128 MB of freed heap.
//
// Process-wide: call once at start-up, before the first frame, from main()
// of a program that runs the pipeline (scenekbd --source, benchmarks). The
// library never calls it on its own. No-op where mallopt is unavailable.
#pragma once

namespace scenekb::perception {

// True when the settings were applied.
bool ConfigureAllocatorForFrames();

}  // namespace scenekb::perception
