// A minimal FMI 2.0 importer for the robot FMU: dlopen the binary, nothing else.
//
//   fmu_driver check <binary.so> <resources file URI> <guid>
//       instantiate / step / get+set / serialize / bad input / reset / free, 3 rounds
//       (run under valgrind by tests/test_fmu_valgrind.py)
//   fmu_driver bench <binary.so> <resources file URI> <guid> <steps> <h_comm>
//       prints the mean wall time of one fmi2DoStep (and of setReal+doStep+getReal)
//       in ns (bench/fmu.py)
#include <dlfcn.h>

#include <chrono>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "fmi2Functions.h"

namespace {

int g_errors_logged = 0;
bool g_quiet = false;

void logger(fmi2ComponentEnvironment, fmi2String name, fmi2Status status, fmi2String category,
            fmi2String message, ...) {
  if (status >= fmi2Error) ++g_errors_logged;
  if (g_quiet) return;
  va_list ap;
  va_start(ap, message);
  std::fprintf(stderr, "[%s %d %s] ", name, static_cast<int>(status), category);
  std::vfprintf(stderr, message, ap);
  std::fprintf(stderr, "\n");
  va_end(ap);
}

template <typename F>
F load(void* lib, const char* name) {
  void* p = dlsym(lib, name);
  if (!p) {
    std::fprintf(stderr, "missing symbol %s\n", name);
    std::exit(2);
  }
  return reinterpret_cast<F>(p);
}

#define CHECK(expr)                                                          \
  do {                                                                       \
    if ((expr) != fmi2OK) {                                                  \
      std::fprintf(stderr, "%s:%d: %s failed\n", __FILE__, __LINE__, #expr); \
      std::exit(3);                                                          \
    }                                                                        \
  } while (0)

// Joint-range warnings are expected while the unactuated arm swings.
#define CHECK_WARN(expr)                                                     \
  do {                                                                       \
    if ((expr) > fmi2Warning) {                                              \
      std::fprintf(stderr, "%s:%d: %s failed\n", __FILE__, __LINE__, #expr); \
      std::exit(3);                                                          \
    }                                                                        \
  } while (0)

struct Api {
  fmi2InstantiateTYPE* instantiate;
  fmi2FreeInstanceTYPE* free_instance;
  fmi2SetupExperimentTYPE* setup;
  fmi2EnterInitializationModeTYPE* enter_init;
  fmi2ExitInitializationModeTYPE* exit_init;
  fmi2SetRealTYPE* set_real;
  fmi2GetRealTYPE* get_real;
  fmi2DoStepTYPE* do_step;
  fmi2GetFMUstateTYPE* get_state;
  fmi2SetFMUstateTYPE* set_state;
  fmi2FreeFMUstateTYPE* free_state;
  fmi2SerializedFMUstateSizeTYPE* ser_size;
  fmi2SerializeFMUstateTYPE* serialize;
  fmi2DeSerializeFMUstateTYPE* deserialize;
  fmi2GetDirectionalDerivativeTYPE* dir_der;
  fmi2ResetTYPE* reset;
  fmi2TerminateTYPE* terminate;
};

Api load_api(void* lib) {
  Api a;
  a.instantiate = load<fmi2InstantiateTYPE*>(lib, "fmi2Instantiate");
  a.free_instance = load<fmi2FreeInstanceTYPE*>(lib, "fmi2FreeInstance");
  a.setup = load<fmi2SetupExperimentTYPE*>(lib, "fmi2SetupExperiment");
  a.enter_init = load<fmi2EnterInitializationModeTYPE*>(lib, "fmi2EnterInitializationMode");
  a.exit_init = load<fmi2ExitInitializationModeTYPE*>(lib, "fmi2ExitInitializationMode");
  a.set_real = load<fmi2SetRealTYPE*>(lib, "fmi2SetReal");
  a.get_real = load<fmi2GetRealTYPE*>(lib, "fmi2GetReal");
  a.do_step = load<fmi2DoStepTYPE*>(lib, "fmi2DoStep");
  a.get_state = load<fmi2GetFMUstateTYPE*>(lib, "fmi2GetFMUstate");
  a.set_state = load<fmi2SetFMUstateTYPE*>(lib, "fmi2SetFMUstate");
  a.free_state = load<fmi2FreeFMUstateTYPE*>(lib, "fmi2FreeFMUstate");
  a.ser_size = load<fmi2SerializedFMUstateSizeTYPE*>(lib, "fmi2SerializedFMUstateSize");
  a.serialize = load<fmi2SerializeFMUstateTYPE*>(lib, "fmi2SerializeFMUstate");
  a.deserialize = load<fmi2DeSerializeFMUstateTYPE*>(lib, "fmi2DeSerializeFMUstate");
  a.dir_der = load<fmi2GetDirectionalDerivativeTYPE*>(lib, "fmi2GetDirectionalDerivative");
  a.reset = load<fmi2ResetTYPE*>(lib, "fmi2Reset");
  a.terminate = load<fmi2TerminateTYPE*>(lib, "fmi2Terminate");
  return a;
}

// Value references: group * 1024 + index (fmu/variables.py).
const fmi2ValueReference kTau[6] = {0, 1, 2, 3, 4, 5};
const fmi2ValueReference kQ[6] = {2048, 2049, 2050, 2051, 2052, 2053};
const fmi2ValueReference kQdd1 = 4096;

int check(const Api& a, const char* res, const char* guid) {
  fmi2CallbackFunctions cb = {logger, nullptr, nullptr, nullptr, nullptr};
  for (int round = 0; round < 3; ++round) {
    fmi2Component c = a.instantiate("robot", fmi2CoSimulation, guid, res, &cb, fmi2False, fmi2False);
    if (!c) return 4;
    CHECK(a.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK(a.enter_init(c));
    CHECK(a.exit_init(c));
    double tau[6] = {100, -200, 50, 5, -3, 1}, q[6];
    double t = 0.0;
    for (int k = 0; k < 200; ++k) {
      tau[0] = 100.0 * std::sin(0.01 * k);
      CHECK(a.set_real(c, kTau, 6, tau));
      CHECK(a.do_step(c, t, 1e-3, fmi2True));
      t += 1e-3;
      CHECK(a.get_real(c, kQ, 6, q));
    }
    fmi2FMUstate s = nullptr, s2 = nullptr;
    CHECK(a.get_state(c, &s));
    size_t size = 0;
    CHECK(a.ser_size(c, s, &size));
    std::vector<fmi2Byte> buf(size);
    CHECK(a.serialize(c, s, buf.data(), size));
    CHECK(a.deserialize(c, buf.data(), size, &s2));
    CHECK(a.do_step(c, t, 2.5e-3, fmi2True));
    CHECK(a.set_state(c, s2));
    CHECK(a.do_step(c, t, 1e-3, fmi2True));
    double seed = 1.0, d = 0.0;
    CHECK(a.dir_der(c, &kQdd1, 1, &kTau[0], 1, &seed, &d));
    CHECK(a.free_state(c, &s));
    CHECK(a.free_state(c, &s2));
    // bad input: error, then reset and a few more steps
    const double nan = std::nan("");
    g_quiet = true;
    if (a.set_real(c, kTau, 1, &nan) != fmi2Error) return 5;
    g_quiet = false;
    CHECK(a.reset(c));
    CHECK(a.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    CHECK(a.enter_init(c));
    CHECK(a.exit_init(c));
    CHECK(a.do_step(c, 0.0, 1e-3, fmi2True));
    CHECK(a.terminate(c));
    a.free_instance(c);
  }
  // A wrong GUID gives no instance (and no leak).
  g_quiet = true;
  fmi2Component bad = a.instantiate("robot", fmi2CoSimulation, "{wrong}", res, &cb, fmi2False, fmi2False);
  g_quiet = false;
  if (bad) return 6;
  std::printf("ok %d\n", g_errors_logged);
  return 0;
}

int bench(const Api& a, const char* res, const char* guid, long steps, double H) {
  fmi2CallbackFunctions cb = {logger, nullptr, nullptr, nullptr, nullptr};
  g_quiet = true;
  fmi2Component c = a.instantiate("robot", fmi2CoSimulation, guid, res, &cb, fmi2False, fmi2False);
  if (!c) return 4;
  CHECK(a.setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
  CHECK(a.enter_init(c));
  CHECK_WARN(a.exit_init(c));
  // Gravity compensation-like constant torques keep the arm near its start pose.
  double tau[6] = {0, 0, 0, 0, 0, 0}, q[6];
  CHECK(a.set_real(c, kTau, 6, tau));
  double t = 0.0;
  for (long k = 0; k < steps / 10; ++k, t += H) CHECK_WARN(a.do_step(c, t, H, fmi2True));  // warm up
  auto t0 = std::chrono::steady_clock::now();
  for (long k = 0; k < steps; ++k, t += H) CHECK_WARN(a.do_step(c, t, H, fmi2True));
  auto t1 = std::chrono::steady_clock::now();
  for (long k = 0; k < steps; ++k, t += H) {
    CHECK(a.set_real(c, kTau, 6, tau));
    CHECK_WARN(a.do_step(c, t, H, fmi2True));
    CHECK(a.get_real(c, kQ, 6, q));
  }
  auto t2 = std::chrono::steady_clock::now();
  const double ns_step = std::chrono::duration<double, std::nano>(t1 - t0).count() / steps;
  const double ns_io = std::chrono::duration<double, std::nano>(t2 - t1).count() / steps;
  std::printf("%.1f %.1f\n", ns_step, ns_io);
  a.free_instance(c);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 5) {
    std::fprintf(stderr, "usage: %s check|bench binary.so resources-uri guid [steps H]\n", argv[0]);
    return 1;
  }
  void* lib = dlopen(argv[2], RTLD_NOW | RTLD_LOCAL);
  if (!lib) {
    std::fprintf(stderr, "dlopen: %s\n", dlerror());
    return 2;
  }
  const Api a = load_api(lib);
  int rc = 1;
  if (std::strcmp(argv[1], "check") == 0) rc = check(a, argv[3], argv[4]);
  else if (std::strcmp(argv[1], "bench") == 0 && argc >= 7)
    rc = bench(a, argv[3], argv[4], std::atol(argv[5]), std::atof(argv[6]));
  dlclose(lib);
  return rc;
}
