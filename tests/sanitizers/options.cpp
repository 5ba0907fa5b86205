// The sanitizers' settings, built into every executable of a sanitizer build (the tests, the
// softarm binary the tests start, the fuzz targets), so a run needs no environment to be strict.
// The ASAN_OPTIONS, UBSAN_OPTIONS and TSAN_OPTIONS variables still override them.
//
// Every finding is fatal (halt_on_error; UBSan is also built with -fno-sanitize-recover=all) and
// exits with 66, a status softarm itself never uses, so a test that checks a child's exit status
// sees it too.

// The runtimes look these functions up by name.
// NOLINTBEGIN(bugprone-reserved-identifier)
extern "C" const char* __asan_default_options() {
  return "halt_on_error=1:exitcode=66:detect_leaks=1:detect_stack_use_after_return=1:"
         "check_initialization_order=1:strict_init_order=1:strict_string_checks=1";
}

extern "C" const char* __ubsan_default_options() { return "halt_on_error=1:print_stacktrace=1:exitcode=66"; }

// tsan.supp beside this file: reports inside Debian's (uninstrumented) libraries, each with why.
extern "C" const char* __tsan_default_options() {
  return "halt_on_error=1:exitcode=66:second_deadlock_stack=1:suppressions=" SOFTARM_TSAN_SUPPRESSIONS;
}
// NOLINTEND(bugprone-reserved-identifier)
