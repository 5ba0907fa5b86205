// Counts C++ heap allocations, so real-time tests can check a call makes none: the replacement
// global operator new of the test executable. Include it in exactly one file of an executable
// (a test file is one executable here).
#pragma once

#include <atomic>
#include <cstdlib>
#include <new>

#if defined(__has_feature)
#if __has_feature(thread_sanitizer)
#define SOFTARM_TSAN 1
#endif
#endif
#ifdef SOFTARM_TSAN
#include <sanitizer/allocator_interface.h>
#endif

namespace softarm::testing {
inline std::atomic<long> g_allocations{0};   // every thread
inline thread_local long t_allocations = 0;  // this thread only
}  // namespace softarm::testing

#ifdef SOFTARM_TSAN
// ThreadSanitizer's runtime defines the global operator new and delete itself (a replacement
// would be a second definition), so count through its allocator's hook instead: every heap
// allocation, new or malloc, goes through it.
namespace softarm::testing {
inline void count_allocation(const volatile void*, std::size_t) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  ++t_allocations;
}
inline void ignore_free(const volatile void*) {}  // the runtime takes both hooks or none
inline const int g_allocation_hook = __sanitizer_install_malloc_and_free_hooks(count_allocation, ignore_free);
}  // namespace softarm::testing
#else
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
#endif
