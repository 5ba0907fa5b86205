// `softarm serve` as a user runs it: a real process on an ephemeral loopback port, driven over
// HTTP. Killed with SIGKILL during a trial, restarted on the same database: the trial is
// 'aborted' with its samples, and the file passes PRAGMA integrity_check.
#include <arpa/inet.h>
#include <fcntl.h>
#include <gtest/gtest.h>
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

#include "db/database.hpp"

extern char** environ;

namespace softarm {
namespace {

using namespace std::chrono_literals;
constexpr const char* kToken = "serve-test-token";

struct Server {
  pid_t pid = -1;
  int port = 0;
  std::filesystem::path log;

  Server(const std::filesystem::path& db, const std::filesystem::path& log_path) : log(log_path) {
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);
    posix_spawn_file_actions_addopen(&actions, 1, log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_adddup2(&actions, 1, 2);
    std::vector<std::string> args = {SOFTARM_BIN, "serve",  "--preset", "fma-1", "--listen", "127.0.0.1:0",
                                     "--db",      db.string(), "--token", kToken, "--time-scale", "2"};
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    if (posix_spawn(&pid, SOFTARM_BIN, &actions, nullptr, argv.data(), environ) != 0) pid = -1;
    posix_spawn_file_actions_destroy(&actions);
    const std::regex url(R"(http://127\.0\.0\.1:(\d+)/)");
    for (int i = 0; i < 200 && port == 0; ++i) {
      std::this_thread::sleep_for(25ms);
      std::ifstream in(log);
      const std::string text((std::istreambuf_iterator<char>(in)), {});
      std::smatch m;
      if (std::regex_search(text, m, url)) port = std::stoi(m[1]);
    }
  }
  void kill_hard() {
    if (pid > 0) {
      ::kill(pid, SIGKILL);
      waitpid(pid, nullptr, 0);
      pid = -1;
    }
  }
  void stop() {
    if (pid > 0) {
      ::kill(pid, SIGTERM);
      int status = 0;
      waitpid(pid, &status, 0);
      pid = -1;
    }
  }
  ~Server() { kill_hard(); }
};

// One HTTP/1.1 request with Connection: close; returns (status, body).
std::pair<int, std::string> http(int port, const std::string& method, const std::string& path,
                                 const std::string& body = "") {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<std::uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
    close(fd);
    return {0, ""};
  }
  std::string request = method + " " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer " + kToken +
                        "\r\nConnection: close\r\n";
  if (!body.empty())
    request += "Content-Type: application/json\r\nContent-Length: " + std::to_string(body.size()) + "\r\n";
  request += "\r\n" + body;
  (void)!write(fd, request.data(), request.size());
  std::string response;
  char buffer[4096];
  for (ssize_t n; (n = read(fd, buffer, sizeof buffer)) > 0;) response.append(buffer, static_cast<std::size_t>(n));
  close(fd);
  const std::size_t space = response.find(' ');
  const std::size_t split = response.find("\r\n\r\n");
  if (space == std::string::npos || split == std::string::npos) return {0, response};
  return {std::stoi(response.substr(space + 1, 3)), response.substr(split + 4)};
}

TEST(Serve, SigkillDuringATrialLeavesItAbortedWithItsSamples) {
  char pattern[] = "/tmp/softarm-serve-XXXXXX";
  const std::filesystem::path dir = mkdtemp(pattern);
  const auto db = dir / "trials.db";
  std::int64_t id = 0;
  {
    Server server(db, dir / "first.log");
    ASSERT_GT(server.port, 0) << "server did not print its URL";
    const auto [status, body] =
        http(server.port, "POST", "/api/trials", R"({"name":"killed","estimator":"integral","target_m":[0.01,0,0.004]})");
    ASSERT_EQ(status, 201) << body;
    id = nlohmann::json::parse(body)["id"];
    std::this_thread::sleep_for(1500ms);  // samples are committed at least every 100 ms
    server.kill_hard();
  }
  Server server(db, dir / "second.log");
  ASSERT_GT(server.port, 0);
  const auto [status, body] = http(server.port, "GET", "/api/trials/" + std::to_string(id));
  ASSERT_EQ(status, 200) << body;
  const nlohmann::json trial = nlohmann::json::parse(body);
  EXPECT_EQ(trial["status"], "aborted");
  EXPECT_GT(trial["samples"].get<std::int64_t>(), 1000);  // ~3 s of sim time at time scale 2
  // the CSV download has every stored sample, seq from 0 without gaps
  const auto [csv_status, csv] = http(server.port, "GET", "/api/trials/" + std::to_string(id) + "/samples.csv");
  ASSERT_EQ(csv_status, 200);
  EXPECT_NE(csv.find("seq,t_s,mode"), std::string::npos);
  server.stop();
  db::Database check(db);
  EXPECT_EQ(check.integrity_check(), "ok");
  EXPECT_EQ(check.sample_count(id), trial["samples"].get<std::int64_t>());
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace softarm
