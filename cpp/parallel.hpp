// How the core's per-particle loops use the OpenMP threads.
//
// A loop over n items runs on the threads only when n > kParallelMin and more than one thread
// is available (threaded(n)); otherwise it is a plain loop. It is not written as a parallel
// region with an if() clause: entering even a serialised region costs about 0.7 µs (libgomp
// allocates a team and wakes a futex on leaving it), and a step of a 500-particle column runs
// some twenty such loops. The plain loop visits the items in the order one thread does, so the
// results never depend on the path taken (reductions here are min/max only, exact in any order).
#pragma once

#include <cstdint>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace msph {

// Loops over fewer items than this run on one thread: a parallel region costs more than
// they do (and much more when another process holds a core). The results do not depend on it.
inline constexpr std::int64_t kParallelMin = 4096;

// Whether a loop over n items runs on the OpenMP threads.
inline bool threaded(std::int64_t n) {
#ifdef _OPENMP
  return n > kParallelMin && omp_get_max_threads() > 1;
#else
  (void)n;
  return false;
#endif
}

// This thread's contiguous share [lo, hi) of n items, in the order of the threads (inside a
// parallel region; all of them outside one or without OpenMP).
inline void thread_range(std::int64_t n, std::int64_t& lo, std::int64_t& hi) {
  lo = 0;
  hi = n;
#ifdef _OPENMP
  const std::int64_t nt = omp_get_num_threads(), id = omp_get_thread_num();
  lo = n * id / nt;
  hi = n * (id + 1) / nt;
#endif
}

// body(i) for i = 0 .. n-1: a static schedule on the threads, or a plain loop (threaded(work),
// work the number of items the whole loop touches: n unless given).
//
// Each path runs its own copy of the callable, a local whose address is never taken: the
// compiler keeps what it captures in registers. (Called through the caller's closure, whose
// address the other path hands to the OpenMP runtime, every capture was reloaded after each
// store that might alias it: measured 10 % slower on the paper case's conduction pass.) A
// callable is a small closure (pointers, references, a few numbers): the copy costs nothing.
template <class Body>
inline void parallel_for(std::int64_t n, const Body& body, std::int64_t work = -1) {
  if (threaded(work < 0 ? n : work)) {
#pragma omp parallel
    {
      Body b = body;
#pragma omp for schedule(static)
      for (std::int64_t i = 0; i < n; ++i) b(i);
    }
  } else {
    Body b = body;
    for (std::int64_t i = 0; i < n; ++i) b(i);
  }
}

// f() once on every thread of a parallel region (threads), or once here. Inside f, a thread's
// share comes from omp_get_num_threads() / omp_get_thread_num(), which read 1 and 0 outside a
// region: the whole range. (Each thread calls its own copy of f, as parallel_for does.)
template <class F>
inline void parallel_region(bool threads, const F& f) {
  if (threads) {
#pragma omp parallel
    {
      F g = f;
      g();
    }
  } else {
    F g = f;
    g();
  }
}

}  // namespace msph
