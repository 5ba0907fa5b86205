// `softarm serve`: the controller (App) behind the HTTP / WebSocket transport until SIGINT or
// SIGTERM.
#pragma once

#include "server/cli.hpp"

namespace softarm::server {

int run_serve(const ServeOptions& options);

}  // namespace softarm::server
