// The fuzz harnesses that need Prolog initialise it once, plainly: no
// scene.pl, and no signal handlers of its own (libFuzzer and ASan have
// theirs; inputs are short, so nothing nests deep enough to need Prolog's
// C-stack guard).
#pragma once

#include <SWI-Prolog.h>

#include <cstdlib>

inline void InitialisePrologForFuzzing() {
  static char a0[] = "fuzz", a1[] = "--signals=false", a2[] = "-q", a3[] = "--no-tty",
              a4[] = "--no-packs";
  static char* av[] = {a0, a1, a2, a3, a4, nullptr};
  if (!PL_initialise(5, av)) std::abort();
}
