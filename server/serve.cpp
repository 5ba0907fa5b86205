#include "server/serve.hpp"

#include <pthread.h>
#include <csignal>
#include <iostream>

#include "server/app.hpp"
#include "server/http_server.hpp"

#ifndef SOFTARM_SOURCE_DIR  // the default --web-root: web/ of this source tree (server/CMakeLists.txt)
#error "SOFTARM_SOURCE_DIR comes from the build (server/CMakeLists.txt); build with CMake"
#endif

namespace softarm::server {

StopSignals::StopSignals() {
  sigemptyset(&set_);
  sigaddset(&set_, SIGINT);
  sigaddset(&set_, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &set_, nullptr);
  std::signal(SIGHUP, SIG_IGN);
  std::signal(SIGPIPE, SIG_IGN);
}

int StopSignals::wait() {
  int signal = 0;
  sigwait(&set_, &signal);
  return signal;
}

int run_serve(const ServeOptions& options) {
  StopSignals stop_signals;  // before any thread starts

  AppOptions app_options;
  app_options.preset = options.preset;
  app_options.plant = options.plant;
  app_options.db_path = options.db;
  app_options.time_scale = options.time_scale;
  app_options.config_path = options.config;
  app_options.shaping = options.shaping;
  app_options.min_free_bytes = static_cast<std::uint64_t>(options.min_free_mb * 1024.0 * 1024.0);
  App app(app_options);
  HttpServerOptions http;
  http.address = options.listen_host;
  http.port = options.listen_port;
  http.token = options.token.empty() ? generate_token() : options.token;
  http.allowed_hosts = options.allow_hosts;
  http.web_root = options.web_root.empty() ? std::filesystem::path(SOFTARM_SOURCE_DIR) / "web"
                                           : std::filesystem::path(options.web_root);
  HttpServer server(app, http);
  server.start();
  std::cout << "softarm " << kVersion << ": preset " << options.preset << " on the " << options.plant << " plant"
            << (options.time_scale != 1.0 ? " (time scale " + std::to_string(options.time_scale) + ")" : "")
            << ", trials in " << options.db << "\n"
            << "dashboard: " << server.dashboard_url() << std::endl;

  const int signal = stop_signals.wait();
  std::cout << "softarm: stopping (" << (signal == SIGINT ? "SIGINT" : "SIGTERM") << ")" << std::endl;
  // The running trial ends as 'stopped' with its metrics while clients can still hear of it;
  // then the transport closes, and the loop and the writer stop with the App.
  app.shutdown();
  server.stop();
  return 0;
}

}  // namespace softarm::server
