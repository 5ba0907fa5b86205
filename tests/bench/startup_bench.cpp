// Startup of the `softarm` binary (issue 13, item 2): `softarm --help` run again and again, wall
// and CPU time per run (the child's user + system time from wait4), and the shared libraries the
// dynamic loader maps for it (LD_TRACE_LOADED_OBJECTS, what ldd prints: nothing of softarm runs),
// against a trivial executable (/bin/true) in the same run as the baseline. Before our own PNG
// encoder, OpenCV's imgcodecs alone brought ~140 of the binary's libraries.
#include <benchmark/benchmark.h>

#include <fcntl.h>
#include <spawn.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <stdexcept>
#include <string>
#include <vector>

extern char** environ;

namespace {

struct Run {
  double cpu_s = 0.0;
};

// Spawns `argv` with stdout and stderr to /dev/null (or stdout to `out_fd`) and `extra_env` added.
pid_t spawn(const std::vector<std::string>& args, int out_fd, const std::vector<std::string>& extra_env) {
  std::vector<char*> argv;
  for (const std::string& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  std::vector<std::string> env_storage(extra_env);
  for (char** e = environ; *e != nullptr; ++e) env_storage.emplace_back(*e);
  std::vector<char*> envp;
  for (std::string& e : env_storage) envp.push_back(e.data());
  envp.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  if (out_fd >= 0) {
    posix_spawn_file_actions_adddup2(&actions, out_fd, STDOUT_FILENO);
  } else {
    posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, "/dev/null", O_WRONLY, 0);
  }
  posix_spawn_file_actions_addopen(&actions, STDERR_FILENO, "/dev/null", O_WRONLY, 0);
  pid_t pid = 0;
  const int rc = posix_spawn(&pid, argv[0], &actions, nullptr, argv.data(), envp.data());
  posix_spawn_file_actions_destroy(&actions);
  if (rc != 0) throw std::runtime_error("startup_bench: cannot run " + args[0]);
  return pid;
}

Run run_once(const std::vector<std::string>& args) {
  const pid_t pid = spawn(args, -1, {});
  int status = 0;
  rusage usage{};
  if (wait4(pid, &status, 0, &usage) != pid || !WIFEXITED(status) || WEXITSTATUS(status) != 0) {
    throw std::runtime_error("startup_bench: " + args[0] + " failed");
  }
  const auto seconds = [](const timeval& t) {
    return static_cast<double>(t.tv_sec) + static_cast<double>(t.tv_usec) * 1e-6;
  };
  return Run{seconds(usage.ru_utime) + seconds(usage.ru_stime)};
}

// The shared libraries the loader maps for `binary` (ldd's list; the vDSO is not a file).
int shared_libraries(const std::string& binary) {
  int fds[2];
  if (pipe(fds) != 0) throw std::runtime_error("startup_bench: pipe");
  const pid_t pid = spawn({binary}, fds[1], {"LD_TRACE_LOADED_OBJECTS=1"});
  close(fds[1]);
  std::string text;
  char buffer[4096];
  for (ssize_t n; (n = read(fds[0], buffer, sizeof buffer)) > 0;) text.append(buffer, static_cast<std::size_t>(n));
  close(fds[0]);
  int status = 0;
  waitpid(pid, &status, 0);
  int count = 0;
  std::size_t begin = 0;
  while (begin < text.size()) {
    std::size_t end = text.find('\n', begin);
    if (end == std::string::npos) end = text.size();
    const std::string line = text.substr(begin, end - begin);
    if (line.find("linux-vdso") == std::string::npos && line.find('/') != std::string::npos) ++count;
    begin = end + 1;
  }
  return count;
}

void measure(benchmark::State& state, const std::vector<std::string>& args) {
  double cpu_s = 0.0;
  for (auto _ : state) cpu_s += run_once(args).cpu_s;
  const double runs = static_cast<double>(state.iterations());
  state.counters["cpu_ms"] = benchmark::Counter(1e3 * cpu_s / runs);
  state.counters["shared_libs"] = benchmark::Counter(shared_libraries(args[0]));
}

// Wall time per run is the benchmark's own (real time); cpu_ms the child's.
void BM_SoftarmHelp(benchmark::State& state) { measure(state, {SOFTARM_BIN, "--help"}); }
void BM_TrivialExecutable(benchmark::State& state) { measure(state, {"/bin/true"}); }

BENCHMARK(BM_TrivialExecutable)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_SoftarmHelp)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

// SOFTARM_STARTUP_COMPARE=<another softarm binary> (a build of another commit) adds its
// `--help` to the same run.
int main(int argc, char** argv) {
  std::string other;
  if (const char* path = std::getenv("SOFTARM_STARTUP_COMPARE"); path != nullptr && *path != '\0') {
    other = path;
    benchmark::RegisterBenchmark("BM_CompareSoftarmHelp",
                                 [other](benchmark::State& state) {
                                   measure(state, {other, "--help"});
                                 })
        ->Unit(benchmark::kMillisecond)
        ->UseRealTime();
  }
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
