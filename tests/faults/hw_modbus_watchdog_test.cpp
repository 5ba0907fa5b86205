// Issue 9, item 12, with nothing in this process but a Modbus client: a real `softarm emulate`
// (the lab's devices) and a real `softarm serve --plant hardware` on the lab.json it wrote. The
// server pressurises the chambers, then dies by SIGKILL. Its own pressure watchdog dies with it;
// the output module's watchdog, which the driver armed at start, sets the safe values (vent)
// within its timeout. Before, the registers kept the last pressures (36 and 9 kPa were seen).
#include <gtest/gtest.h>
#include <modbus.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "tests/server/serve_support.hpp"
#include "tests/temp_dir.hpp"

namespace softarm {
namespace {

using namespace std::chrono_literals;
using Json = nlohmann::json;
using Clock = std::chrono::steady_clock;
using testing::http;

double pressure_sum_kpa(const Json& state) {
  double sum = 0.0;
  for (const Json& segment : state["segments"])
    for (const Json& p : segment["pressure_kpa"]) sum += p.get<double>();
  return sum;
}

TEST(HwModbusWatchdog, SigkillOfTheServerVentsTheChambersWithinTheModulesTimeout) {
  testing::TempDir dir("softarm-hw-watchdog");
  const auto config = dir.file("lab.json");
  testing::EmulateProcess emulate(config, dir.file("emulate.log"), {"--preset", "fma-1"});
  ASSERT_GT(emulate.pid, 0);
  const Json& lab = emulate.lab;
  ASSERT_FALSE(lab.is_null()) << emulate.log_text();
  const Json& pressure = lab["pressure"];
  ASSERT_TRUE(pressure.contains("module_watchdog")) << pressure.dump();
  const auto timeout = std::chrono::milliseconds(pressure["module_watchdog"]["timeout_ms"].get<int>());
  int first = 65535, last = 0;
  std::vector<std::uint16_t> vent;  // by register: each channel's raw at 0 kPa
  for (const Json& c : pressure["channels"]) {
    first = std::min(first, c["address"].get<int>());
    last = std::max(last, c["address"].get<int>());
  }
  vent.assign(static_cast<std::size_t>(last - first + 1), 0);
  for (const Json& c : pressure["channels"])
    vent[static_cast<std::size_t>(c["address"].get<int>() - first)] = c["raw_min"];

  auto serve = std::make_unique<testing::ServeProcess>(
      dir.file("trials.db"), dir.file("serve.log"),
      std::vector<std::string>{"--plant", "hardware", "--preset", "fma-1", "--config", config.string()});
  ASSERT_GT(serve->port, 0) << serve->log_text();
  // A target that takes pressure, and the driver writing it.
  const auto set =
      http(serve->port, "POST", "/api/target", Json{{"target_m", Json::array({0.010, 0.0, 0.004})}}.dump());
  ASSERT_EQ(set.status, 200) << set.body;
  Json state;
  for (int i = 0; i < 300; ++i) {
    state = Json::parse(http(serve->port, "GET", "/api/state").body, nullptr, false);
    if (state.is_object() && pressure_sum_kpa(state) > 10.0) break;
    std::this_thread::sleep_for(20ms);
  }
  ASSERT_GT(pressure_sum_kpa(state), 10.0) << state.dump();

  const auto killed = Clock::now();
  serve->kill_hard();
  // The module serves one client at a time: the dead server's connection closes, ours is next.
  modbus_t* client = modbus_new_tcp("127.0.0.1", pressure["port"].get<int>());
  ASSERT_NE(client, nullptr);
  modbus_set_response_timeout(client, 1, 0);
  ASSERT_EQ(modbus_connect(client), 0) << modbus_strerror(errno);
  std::vector<std::uint16_t> registers(vent.size());
  std::vector<std::uint16_t> first_read;
  double vented_ms = -1.0;
  while (Clock::now() - killed < 3s) {
    if (modbus_read_registers(client, first, static_cast<int>(registers.size()), registers.data()) ==
        static_cast<int>(registers.size())) {
      if (first_read.empty()) first_read = registers;
      if (registers == vent) {
        vented_ms = std::chrono::duration<double, std::milli>(Clock::now() - killed).count();
        break;
      }
    }
    std::this_thread::sleep_for(2ms);
  }
  modbus_close(client);
  modbus_free(client);
  ASSERT_GE(vented_ms, 0.0) << "the chambers stay pressurised after the server died: registers "
                            << ::testing::PrintToString(registers);
  std::printf("[ module watchdog ] SIGKILL -> vent: %.0f ms (module timeout %lld ms); first read after the kill %s\n",
              vented_ms, static_cast<long long>(timeout.count()), ::testing::PrintToString(first_read).c_str());
  // Within the module's timeout of the last write (which came before the kill), and the wait
  // slice of the emulator; the margin is for a loaded machine.
  EXPECT_LT(vented_ms, static_cast<double>(timeout.count()) + 300.0);
  const int status = emulate.stop();
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << emulate.log_text();
}

}  // namespace
}  // namespace softarm
