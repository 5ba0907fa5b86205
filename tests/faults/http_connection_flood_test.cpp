// Issue 9 item 2 against a real `softarm serve`: 300 idle sockets and a reconnecting slowloris,
// all from the operator's own address (loopback), lock nobody out: every operator request and
// every e-stop gets its answer.
#include <gtest/gtest.h>

#include "tests/faults/http_load_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm::testing {
namespace {

using namespace std::chrono_literals;

TEST(HttpConnectionFlood, IdleSocketsAndASlowlorisLockNobodyOut) {
  const TempDir dir("softarm-http-flood");
  ServeProcess serve(dir.file("t.db"), dir.file("serve.log"), {"--preset", "paper-sim"});
  ASSERT_GT(serve.port, 0) << serve.log_text();

  IdleSockets idle(serve.port, 300);
  EXPECT_EQ(idle.connected(), 300);  // the kernel takes them all; the server decides
  Slowloris slowloris(serve.port, 4, 200ms);

  int state_ok = 0;
  int estop_ok = 0;
  double slowest_ms = 0.0;
  for (int i = 0; i < 40; ++i) {
    const auto start = Clock::now();
    state_ok += http(serve.port, "GET", "/api/state").status == 200;
    slowest_ms = std::max(slowest_ms, ms_since(start));
    if (i % 4 == 0) {
      const TimedEstop e = http_estop(serve.port);
      estop_ok += e.ok;
      slowest_ms = std::max(slowest_ms, e.ms);
    }
  }
  WsEstop ws(serve.port);  // an operator's dashboard connects and stops the arm over it
  EXPECT_TRUE(ws.connected());
  const TimedEstop over_ws = ws.estop();
  EXPECT_TRUE(over_ws.ok);
  const int slowloris_connections = slowloris.connections();
  slowloris.stop();

  EXPECT_EQ(state_ok, 40);
  EXPECT_EQ(estop_ok, 10);
  // Each answer is quick, not a wait for a slot to free up (the head timeout is 5 s).
  EXPECT_LT(slowest_ms, 2000.0);
  // The server closed the idle sockets to make room (it keeps at most 32 idle per address).
  EXPECT_GE(idle.closed_by_server(100ms), 300 - 32);
  EXPECT_GE(slowloris_connections, 4);
  const HttpResponse metrics = http(serve.port, "GET", "/metrics");
  EXPECT_NE(metrics.body.find("softarm_http_connections_closed_total{reason=\"evicted\"}"), std::string::npos);
}

TEST(HttpConnectionFlood, ASocketThatSendsNoRequestIsClosedWithinSeconds) {
  const TempDir dir("softarm-http-silent");
  ServeProcess serve(dir.file("t.db"), dir.file("serve.log"), {"--preset", "paper-sim"});
  ASSERT_GT(serve.port, 0) << serve.log_text();
  TcpConnection silent(serve.port);
  TcpConnection slow(serve.port);
  ASSERT_TRUE(silent.connected() && slow.connected());
  ASSERT_TRUE(slow.send("GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\n"));
  const auto start = Clock::now();
  // The head timeout is 5 s; before it, such sockets stayed for the 30 s request timeout.
  EXPECT_TRUE(silent.closed_by_peer(12s));
  EXPECT_TRUE(slow.closed_by_peer(2s));
  EXPECT_LT(ms_since(start), 12000.0);
}

}  // namespace
}  // namespace softarm::testing
