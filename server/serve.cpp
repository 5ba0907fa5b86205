#include "server/serve.hpp"

#include <csignal>
#include <iostream>
#include <pthread.h>

#include "server/app.hpp"
#include "server/http_server.hpp"

#ifndef SOFTARM_SOURCE_DIR
#define SOFTARM_SOURCE_DIR "."
#endif

namespace softarm::server {

int run_serve(const ServeOptions& options) {
  // Block the stop signals in every thread we start; this one waits for them below.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGINT);
  sigaddset(&stop_signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);

  App app(AppOptions{options.preset, options.plant, options.db, options.time_scale, 50, options.config});
  HttpServerOptions http;
  http.address = options.listen_host;
  http.port = options.listen_port;
  http.token = options.token.empty() ? generate_token() : options.token;
  http.web_root = options.web_root.empty() ? std::filesystem::path(SOFTARM_SOURCE_DIR) / "web"
                                           : std::filesystem::path(options.web_root);
  HttpServer server(app, http);
  server.start();
  std::cout << "softarm " << kVersion << ": preset " << options.preset << " on the " << options.plant
            << " plant" << (options.time_scale != 1.0 ? " (time scale " + std::to_string(options.time_scale) + ")" : "")
            << ", trials in " << options.db << "\n"
            << "dashboard: " << server.dashboard_url() << std::endl;

  int signal = 0;
  sigwait(&stop_signals, &signal);
  std::cout << "softarm: stopping (" << (signal == SIGINT ? "SIGINT" : "SIGTERM") << ")" << std::endl;
  server.stop();
  return 0;
}

}  // namespace softarm::server
