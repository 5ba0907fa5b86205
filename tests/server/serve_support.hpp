// A real `softarm serve` process for the tests: started on an ephemeral loopback port with a
// known token and its own database, its output in a log file; and a plain HTTP/1.1 client that
// reads whole responses (chunked ones included) over one connection per request.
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
#include <regex>
#include <string>
#include <thread>
#include <vector>

extern char** environ;

namespace softarm::testing {

inline constexpr const char* kServeToken = "serve-test-token";

struct ServeProcess {
  pid_t pid = -1;
  int port = 0;
  std::filesystem::path log;

  // Extra arguments after `serve --listen 127.0.0.1:0 --db DB --token T`, e.g. a preset.
  ServeProcess(const std::filesystem::path& db, const std::filesystem::path& log_path,
               const std::vector<std::string>& extra)
      : log(log_path) {
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);
    posix_spawn_file_actions_addopen(&actions, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_adddup2(&actions, 1, 2);
    std::vector<std::string> args = {SOFTARM_BIN, "serve", "--listen", "127.0.0.1:0",
                                     "--db",      db.string(), "--token", kServeToken};
    args.insert(args.end(), extra.begin(), extra.end());
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    if (posix_spawn(&pid, SOFTARM_BIN, &actions, nullptr, argv.data(), environ) != 0) pid = -1;
    posix_spawn_file_actions_destroy(&actions);
    // The server prints its dashboard URL once it listens.
    const std::regex url(R"(http://127\.0\.0\.1:(\d+)/)");
    for (int i = 0; i < 400 && port == 0 && pid > 0; ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(25));
      std::ifstream in(log);
      const std::string text((std::istreambuf_iterator<char>(in)), {});
      std::smatch m;
      if (std::regex_search(text, m, url)) port = std::stoi(m[1]);
    }
  }
  ServeProcess(const ServeProcess&) = delete;
  ServeProcess& operator=(const ServeProcess&) = delete;

  void kill_hard() {
    if (pid > 0) {
      ::kill(pid, SIGKILL);
      waitpid(pid, nullptr, 0);
      pid = -1;
    }
  }
  // SIGTERM and wait; the exit status (or -1).
  int stop() {
    int status = -1;
    if (pid > 0) {
      ::kill(pid, SIGTERM);
      waitpid(pid, &status, 0);
      pid = -1;
    }
    return status;
  }
  std::string log_text() const {
    std::ifstream in(log);
    return std::string((std::istreambuf_iterator<char>(in)), {});
  }
  ~ServeProcess() { kill_hard(); }
};

struct HttpResponse {
  int status = 0;      // 0: no connection / unparsable answer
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

// One HTTP/1.1 request with Connection: close and the test token (unless token is empty).
inline HttpResponse http(int port, const std::string& method, const std::string& path,
                         const std::string& body = "", const std::string& token = kServeToken) {
  HttpResponse out;
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<std::uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
    close(fd);
    return out;
  }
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
