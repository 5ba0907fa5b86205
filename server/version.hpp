// The build's version: project(VERSION) in CMakeLists.txt, which softarm_server's compile
// definitions pass in as SOFTARM_VERSION.
#pragma once

#ifndef SOFTARM_VERSION
#error "SOFTARM_VERSION comes from the build (server/CMakeLists.txt); build with CMake"
#endif

namespace softarm::server {

inline constexpr const char* kVersion = SOFTARM_VERSION;
// The Server header of HTTP answers and WebSocket handshakes.
inline constexpr const char* kServerName = "softarm/" SOFTARM_VERSION;

}  // namespace softarm::server
