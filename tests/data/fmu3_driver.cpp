// A minimal importer of both robot FMU binaries (dlopen only), for bench/fmu.py: the
// FMI 3.0 fmi3DoStep against the FMI 2.0 fmi2DoStep in the same process, interleaved.
//
//   fmu3_driver bench <fmi2 binary> <fmi2 resources URI> <guid> <fmi3 binary>
//                     <fmi3 resources path> <instantiation token> <blocks> <steps> <h>
//
// Runs `blocks` rounds; each round times `steps` steps of 1 ms (a) doStep alone and (b)
// set tau[6] + doStep + get q[6] of the FMI 2.0 instance, then the same of the FMI 3.0
// instance. Prints one line per round: ns per step of 2.0 step, 2.0 set+step+get, 3.0
// step, 3.0 set+step+get (the caller takes medians).
#include <dlfcn.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string_view>

#include "fmi2Functions.h"
#include "fmi3Functions.h"

namespace {

void logger2(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...) {}
void logger3(fmi3InstanceEnvironment, fmi3Status, fmi3String, fmi3String) {}

void* open(const char* path) {
  void* lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
  if (!lib) {
    std::fprintf(stderr, "dlopen %s: %s\n", path, dlerror());
    std::exit(2);
  }
  return lib;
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

void need(bool ok, const char* what) {
  if (!ok) {
    std::fprintf(stderr, "%s failed\n", what);
    std::exit(3);
  }
}

using Clock = std::chrono::steady_clock;
double ns_per(Clock::time_point t0, int steps) {
  return std::chrono::duration<double, std::nano>(Clock::now() - t0).count() / steps;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 11 || std::string_view(argv[1]) != "bench") {
    std::fprintf(stderr, "usage: fmu3_driver bench <fmi2.so> <res uri> <guid> <fmi3.so> "
                         "<res path> <token> <blocks> <steps> <h>\n");
    return 1;
  }
  const int blocks = std::atoi(argv[8]), steps = std::atoi(argv[9]);
  const double h = std::atof(argv[10]);

  void* lib2 = open(argv[2]);
  auto instantiate2 = load<fmi2InstantiateTYPE*>(lib2, "fmi2Instantiate");
  auto setup2 = load<fmi2SetupExperimentTYPE*>(lib2, "fmi2SetupExperiment");
  auto enter2 = load<fmi2EnterInitializationModeTYPE*>(lib2, "fmi2EnterInitializationMode");
  auto exit2 = load<fmi2ExitInitializationModeTYPE*>(lib2, "fmi2ExitInitializationMode");
  auto set2 = load<fmi2SetRealTYPE*>(lib2, "fmi2SetReal");
  auto get2 = load<fmi2GetRealTYPE*>(lib2, "fmi2GetReal");
  auto step2 = load<fmi2DoStepTYPE*>(lib2, "fmi2DoStep");
  auto free2 = load<fmi2FreeInstanceTYPE*>(lib2, "fmi2FreeInstance");

  void* lib3 = open(argv[5]);
  auto instantiate3 = load<fmi3InstantiateCoSimulationTYPE*>(lib3, "fmi3InstantiateCoSimulation");
  auto enter3 = load<fmi3EnterInitializationModeTYPE*>(lib3, "fmi3EnterInitializationMode");
  auto exit3 = load<fmi3ExitInitializationModeTYPE*>(lib3, "fmi3ExitInitializationMode");
  auto set3 = load<fmi3SetFloat64TYPE*>(lib3, "fmi3SetFloat64");
  auto get3 = load<fmi3GetFloat64TYPE*>(lib3, "fmi3GetFloat64");
  auto step3 = load<fmi3DoStepTYPE*>(lib3, "fmi3DoStep");
  auto free3 = load<fmi3FreeInstanceTYPE*>(lib3, "fmi3FreeInstance");

  fmi2CallbackFunctions cb = {logger2, nullptr, nullptr, nullptr, nullptr};
  fmi2Component c2 = instantiate2("robot", fmi2CoSimulation, argv[4], argv[3], &cb, fmi2False,
                                  fmi2False);
  need(c2 != nullptr, "fmi2Instantiate");
  need(setup2(c2, fmi2False, 0.0, 0.0, fmi2False, 0.0) == fmi2OK, "fmi2SetupExperiment");
  need(enter2(c2) == fmi2OK && exit2(c2) == fmi2OK, "fmi2 initialization");
  fmi3Instance c3 = instantiate3("robot", argv[7], argv[6], false, false, false, false, nullptr,
                                 0, nullptr, logger3, nullptr);
  need(c3 != nullptr, "fmi3InstantiateCoSimulation");
  need(enter3(c3, false, 0.0, 0.0, false, 0.0) == fmi3OK && exit3(c3) == fmi3OK,
       "fmi3 initialization");

  // Value references: group * 1024 + index (fmu/variables.py); FMI 3.0 arrays tau and q
  // are the references of their first elements.
  const fmi2ValueReference tau2[6] = {0, 1, 2, 3, 4, 5};
  const fmi2ValueReference q2[6] = {2048, 2049, 2050, 2051, 2052, 2053};
  const fmi3ValueReference tau3 = 0, q3 = 2048;
  double tau[6] = {0, 0, 0, 0, 0, 0}, q[6];
  double t2 = 0.0, t3 = 0.0;
  bool event = false, terminate = false, early = false;
  double last = 0.0;
  // Rounds alternate which version goes first, so a drift of the machine's load does not
  // favour one of them.
  auto run2 = [&](double& a, double& b) {
    auto t0 = Clock::now();
    for (int i = 0; i < steps; ++i, t2 += h)
      need(step2(c2, t2, h, fmi2True) <= fmi2Warning, "fmi2DoStep");
    a = ns_per(t0, steps);
    t0 = Clock::now();
    for (int i = 0; i < steps; ++i, t2 += h) {
      set2(c2, tau2, 6, tau);
      need(step2(c2, t2, h, fmi2True) <= fmi2Warning, "fmi2DoStep");
      get2(c2, q2, 6, q);
    }
    b = ns_per(t0, steps);
  };
  auto run3 = [&](double& a, double& b) {
    auto t0 = Clock::now();
    for (int i = 0; i < steps; ++i, t3 += h)
      need(step3(c3, t3, h, true, &event, &terminate, &early, &last) <= fmi3Warning,
           "fmi3DoStep");
    a = ns_per(t0, steps);
    t0 = Clock::now();
    for (int i = 0; i < steps; ++i, t3 += h) {
      set3(c3, &tau3, 1, tau, 6);
      need(step3(c3, t3, h, true, &event, &terminate, &early, &last) <= fmi3Warning,
           "fmi3DoStep");
      get3(c3, &q3, 1, q, 6);
    }
    b = ns_per(t0, steps);
  };
  for (int r = 0; r < blocks; ++r) {
    double a2, b2, a3, b3;
    if (r % 2 == 0) {
      run2(a2, b2);
      run3(a3, b3);
    } else {
      run3(a3, b3);
      run2(a2, b2);
    }
    std::printf("%.1f %.1f %.1f %.1f\n", a2, b2, a3, b3);
  }
  free2(c2);
  free3(c3);
  return 0;
}
