// GET /api/trials/{id}/trial.mcap against a real `softarm serve` (issue 12): clients that go away
// mid-download stop their exports. The server runs at most 4 exports at once (more: 503), so if
// the 4 abandoned exports ran on to the end of a 1 M-sample trial (several seconds each, sharing
// the cores) a fifth download would be refused for that long; stopped, their slots free within
// moments. The e-stop answers throughout.
#include <gtest/gtest.h>

#include <unistd.h>

#include <chrono>
#include <string>
#include <vector>

#include "db/database.hpp"
#include "tests/faults/fault_support.hpp"
#include "tests/temp_dir.hpp"
#include "tests/trial_rows.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

// Sends the request and reads until `bytes` of the response arrived (or the connection ended);
// the socket is returned open.
int start_download(int port, const std::string& path, std::size_t bytes, std::string& got) {
  const int fd = testing::connect_loopback(port);
  if (fd < 0) return -1;
  const std::string request = "GET " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer " +
                              std::string(testing::kServeToken) + "\r\n\r\n";
  (void)!write(fd, request.data(), request.size());
  char buffer[16384];
  while (got.size() < bytes) {
    const ssize_t n = read(fd, buffer, sizeof buffer);
    if (n <= 0) break;
    got.append(buffer, static_cast<std::size_t>(n));
  }
  return fd;
}

TEST(McapDownload, ClientsThatGoAwayStopTheirExports) {
  const testing::TempDir dir("softarm-fault");
  constexpr std::int64_t kSamples = 1'000'000;
  std::int64_t id = 0;
  {
    db::Database database(dir.file("trials.db"));
    id = bench::stored_trial(database, kSamples);
    database.finish_trial(id, db::TrialStatus::kCompleted, "{}", 0);
  }
  testing::ServeProcess server(dir.file("trials.db"), dir.file("serve.log"), {"--preset", "fma-2"});
  ASSERT_GT(server.port, 0) << server.log_text();
  const std::string path = "/api/trials/" + std::to_string(id) + "/trial.mcap";

  // Four downloads (the limit) start, each reads the header and the first chunk, and goes away.
  std::vector<int> sockets;
  for (int i = 0; i < 4; ++i) {
    std::string got;
    const int fd = start_download(server.port, path, 64 * 1024, got);
    ASSERT_GE(fd, 0);
    ASSERT_NE(got.find("HTTP/1.1 200"), std::string::npos) << got.substr(0, 200);
    ASSERT_NE(got.find("application/octet-stream"), std::string::npos);
    ASSERT_NE(got.find("\x89MCAP0\r\n"), std::string::npos) << "the body starts with the magic";
    sockets.push_back(fd);
  }
  const auto gone = Clock::now();
  for (const int fd : sockets) close(fd);  // unread data: the kernel resets the connections

  // The e-stop is not held up by the exports.
  EXPECT_EQ(testing::http_json(server.port, "POST", "/api/estop").status, 200);

  // A fifth download gets a slot soon: the abandoned exports stopped. (Run to the end, the four
  // exports of 1 M samples take several seconds each on two cores.)
  int status = 0;
  const bool slot = testing::wait_until(
      [&] {
        std::string got;
        const int fd = start_download(server.port, path, 16, got);
        close(fd);
        status = got.size() >= 12 ? std::stoi(got.substr(9, 3)) : 0;
        return status == 200;
      },
      3s);
  const double waited_s = std::chrono::duration<double>(Clock::now() - gone).count();
  EXPECT_TRUE(slot) << "last status " << status << " after " << waited_s
                    << " s: the abandoned exports still hold the slots";
  std::cout << "[          ] waited " << waited_s << " s for a download slot after the clients went away\n";
  EXPECT_EQ(testing::http_json(server.port, "GET", "/api/health").status, 200);
}

}  // namespace
}  // namespace softarm
