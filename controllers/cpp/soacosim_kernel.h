/* The native block kernel ABI of soacosim (version 1): what the native engine
 * (cosim/cpp/engine.cpp) calls at every step instead of a Python block's methods.
 *
 * Plain C, so a user's kernel can be built with any C or C++ compiler into a shared library
 * and loaded at run time (docs/native-kernels.md). The built-in kernels of controllers/
 * (controllers/cpp/kernels.cpp) implement the same struct.
 *
 * Semantics are those of the Python block protocol (cosim/core/protocol.py):
 *   - inputs[i]  points at input port i's signal (width = the Python block's port width), in
 *     the order of `input_ports`; the pointers stay the same for a whole run.
 *   - outputs[j] points at output port j's buffer, in the order of `output_ports`; the kernel
 *     writes there (the engine owns the memory; the pointers stay the same for a run).
 *   - outputs(..., ports): compute only the output ports whose bit j is set in `ports`
 *     (bit j = output_ports[j]); only the inputs listed in those ports' `depends_on` may be
 *     read, as for the Python block.
 *   - update(t): advance the discrete state from t to t + sample time (NULL: no state).
 *   - reset(t0): back to the initial state.
 *   - A nonzero return value is a failure: `last_error` then returns a message (owned by the
 *     kernel, valid until the next call); the engine stops the run as the Python master does
 *     for a block that raises. Kernels never throw across this boundary.
 *   - destroy(self) frees everything the kernel owns; the engine calls it once.
 */
#ifndef SOACOSIM_KERNEL_H
#define SOACOSIM_KERNEL_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define SOACOSIM_KERNEL_ABI 1

typedef struct soacosim_kernel {
  int abi;  /* SOACOSIM_KERNEL_ABI */
  void* self;
  int (*reset)(void* self, double t0);
  int (*outputs)(void* self, double t, const double* const* inputs, double* const* outputs,
                 uint64_t ports);
  int (*update)(void* self, double t, const double* const* inputs); /* may be NULL */
  const char* (*last_error)(void* self);
  void (*destroy)(void* self);
} soacosim_kernel;

/* The entry point a user library exports (default symbol name "soacosim_kernel_create"):
 * fill *kernel from `n_params` real parameters, or return nonzero with a message in `error`
 * (at most error_size bytes, NUL-terminated). */
typedef int (*soacosim_kernel_create_fn)(const double* params, size_t n_params,
                                         soacosim_kernel* kernel, char* error,
                                         size_t error_size);

#ifdef __cplusplus
}
#endif

#endif /* SOACOSIM_KERNEL_H */
