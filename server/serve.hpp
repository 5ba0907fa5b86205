// `softarm serve`: the controller (App) behind the HTTP / WebSocket transport until SIGINT or
// SIGTERM.
#pragma once

#include <signal.h>

#include "server/cli.hpp"

namespace softarm::server {

int run_serve(const ServeOptions& options);

// The commands that run until Ctrl-C (serve, emulate): made before any thread starts, it blocks
// SIGINT and SIGTERM in this thread and every thread started later; wait() returns the one that
// came. SIGHUP and SIGPIPE are ignored: a closed terminal or a reader of stdout that went away
// must not end the process that controls the arm (SIGTERM or SIGINT stop it cleanly).
class StopSignals {
 public:
  StopSignals();
  int wait();

 private:
  sigset_t set_{};
};

}  // namespace softarm::server
