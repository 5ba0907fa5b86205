// Child processes for the tests: a program with its output in a log file (ChildProcess), and a
// real `softarm serve` on it (ServeProcess), started on an ephemeral loopback port with a known
// token and its own database, or `softarm emulate` (EmulateProcess) with the lab.json it wrote;
// and a plain HTTP/1.1 client that reads whole responses (chunked
// ones included) over one connection per request.
#pragma once

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>
#include <string>
#include <thread>
#include <vector>

extern char** environ;

namespace softarm::testing {

inline constexpr const char* kServeToken = "serve-test-token";

// `args[0]` run with `args` as its argv: stdin from /dev/null, stdout and stderr into `log`.
// pid is -1 if it could not be started. Destroyed while running: SIGKILL.
class ChildProcess {
 public:
  ChildProcess(std::vector<std::string> args, std::filesystem::path log_path) : log(std::move(log_path)) {
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);
    posix_spawn_file_actions_addopen(&actions, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_adddup2(&actions, 1, 2);
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    if (args.empty() || posix_spawn(&pid, args[0].c_str(), &actions, nullptr, argv.data(), environ) != 0) pid = -1;
    posix_spawn_file_actions_destroy(&actions);
  }
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;
  ~ChildProcess() { kill_hard(); }

  void kill_hard() {
    if (pid > 0) {
      ::kill(pid, SIGKILL);
      waitpid(pid, nullptr, 0);
      pid = -1;
    }
  }
  // SIGTERM and wait; the wait status (or -1).
  int stop() {
    if (pid > 0) ::kill(pid, SIGTERM);
    return wait();
  }
  // Waits for the process to exit by itself; the wait status (or -1).
  int wait() {
    int status = -1;
    if (pid > 0) {
      waitpid(pid, &status, 0);
      pid = -1;
    }
    return status;
  }
  std::string log_text() const {
    std::ifstream in(log);
    return std::string((std::istreambuf_iterator<char>(in)), {});
  }

  pid_t pid = -1;
  const std::filesystem::path log;
};

struct ServeProcess : ChildProcess {
  int port = 0;  // 0: it did not print its URL within 10 s

  // Extra arguments after `serve --listen 127.0.0.1:0 --db DB --token T`, e.g. a preset.
  ServeProcess(const std::filesystem::path& db, const std::filesystem::path& log_path,
               const std::vector<std::string>& extra)
      : ChildProcess(arguments(db, extra), log_path) {
    // The server prints its dashboard URL once it listens.
    const std::regex url(R"(http://127\.0\.0\.1:(\d+)/)");
    for (int i = 0; i < 400 && port == 0 && pid > 0; ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(25));
      const std::string text = log_text();
      std::smatch m;
      if (std::regex_search(text, m, url)) port = std::stoi(m[1]);
    }
  }

 private:
  static std::vector<std::string> arguments(const std::filesystem::path& db, const std::vector<std::string>& extra) {
    std::vector<std::string> args = {SOFTARM_BIN, "serve",     "--listen", "127.0.0.1:0",
                                     "--db",      db.string(), "--token",  kServeToken};
    args.insert(args.end(), extra.begin(), extra.end());
    return args;
  }
};

// `softarm emulate --write-config CONFIG` plus `extra` (e.g. a preset); `lab` is the lab.json it
// wrote, read once the whole file parses (null if it did not within 5 s).
struct EmulateProcess : ChildProcess {
  nlohmann::json lab;

  EmulateProcess(const std::filesystem::path& config, const std::filesystem::path& log_path,
                 const std::vector<std::string>& extra)
      : ChildProcess(arguments(config, extra), log_path) {
    for (int i = 0; i < 200 && lab.is_null() && pid > 0; ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(25));
      lab = nlohmann::json::parse(std::ifstream(config), nullptr, false);
      if (lab.is_discarded()) lab = nlohmann::json();
    }
  }

 private:
  static std::vector<std::string> arguments(const std::filesystem::path& config,
                                            const std::vector<std::string>& extra) {
    std::vector<std::string> args = {SOFTARM_BIN, "emulate", "--write-config", config.string()};
    args.insert(args.end(), extra.begin(), extra.end());
    return args;
  }
};

struct HttpResponse {
  int status = 0;       // 0: no connection / unparsable answer
  std::string headers;  // the raw header block
  std::string body;     // de-chunked
};

inline std::string dechunk(const std::string& raw) {
  std::string out;
  std::size_t at = 0;
  while (at < raw.size()) {
    const std::size_t eol = raw.find("\r\n", at);
    if (eol == std::string::npos) break;
    const std::size_t size = std::stoul(raw.substr(at, eol - at), nullptr, 16);
    if (size == 0) break;
    out.append(raw, eol + 2, size);
    at = eol + 2 + size + 2;
  }
  return out;
}

// A TCP connection to 127.0.0.1:port; -1 if it failed.
inline int connect_loopback(int port) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<std::uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
    close(fd);
    return -1;
  }
  return fd;
}

// One HTTP/1.1 request with Connection: close and the test token (unless token is empty).
inline HttpResponse http(int port, const std::string& method, const std::string& path, const std::string& body = "",
                         const std::string& token = kServeToken) {
  HttpResponse out;
  const int fd = connect_loopback(port);
  if (fd < 0) return out;
  std::string request = method + " " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n";
  if (!token.empty()) request += "Authorization: Bearer " + token + "\r\n";
  if (!body.empty())
    request += "Content-Type: application/json\r\nContent-Length: " + std::to_string(body.size()) + "\r\n";
  request += "\r\n" + body;
  (void)!write(fd, request.data(), request.size());
  std::string response;
  char buffer[65536];
  for (ssize_t n; (n = read(fd, buffer, sizeof buffer)) > 0;) response.append(buffer, static_cast<std::size_t>(n));
  close(fd);
  const std::size_t space = response.find(' ');
  const std::size_t split = response.find("\r\n\r\n");
  if (space == std::string::npos || split == std::string::npos) return out;
  out.status = std::stoi(response.substr(space + 1, 3));
  out.headers = response.substr(0, split);
  out.body = response.substr(split + 4);
  std::string lower = out.headers;
  for (char& c : lower) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  if (lower.find("transfer-encoding: chunked") != std::string::npos) out.body = dechunk(out.body);
  return out;
}

}  // namespace softarm::testing
