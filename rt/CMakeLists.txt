# Header-only real-time handoffs (rt/handoff.hpp): the standard library only. hardware/, db/ and
# server/ use it; it uses nothing of ours.
add_library(softarm_rt INTERFACE)
target_include_directories(softarm_rt INTERFACE ${CMAKE_SOURCE_DIR})
target_compile_features(softarm_rt INTERFACE cxx_std_20)
