// Counts C++ heap allocations, so real-time tests can check a call makes none: the replacement
// global operator new of the test executable. Include it in exactly one file of an executable
// (a test file is one executable here).
#pragma once

#include <atomic>
#include <cstdlib>
#include <new>

namespace softarm::testing {
inline std::atomic<long> g_allocations{0};     // every thread
inline thread_local long t_allocations = 0;    // this thread only
}  // namespace softarm::testing

// GCC's -Wmismatched-new-delete cannot see that these deletes pair with the new below.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
void* operator new(std::size_t size) {
  softarm::testing::g_allocations.fetch_add(1, std::memory_order_relaxed);
  ++softarm::testing::t_allocations;
  if (void* p = std::malloc(size == 0 ? 1 : size)) return p;
  throw std::bad_alloc();
}
void* operator new[](std::size_t size) { return operator new(size); }
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }
#pragma GCC diagnostic pop
