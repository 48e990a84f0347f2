/* A minimal non-Python FMI 3.0 Model Exchange host: loads an FMU's shared library with dlopen,
 * instantiates it (fmi3InstantiateModelExchange), optionally sets one Float64 input, runs the
 * initial event iteration, then integrates the continuous states with N forward Euler steps of
 * size H (fmi3SetTime, fmi3SetContinuousStates, fmi3GetContinuousStateDerivatives,
 * fmi3CompletedIntegratorStep) and prints the states after every step, with 17 significant
 * digits. The Model Exchange counterpart of fmu3_host.c; it knows nothing of Python.
 *
 * usage: fmu3_me_host LIB.so INSTANTIATION_TOKEN RESOURCE_PATH STEPS STEP_SIZE INPUT_VR INPUT_VALUE
 * (INPUT_VR < 0: no input is set)
 * FMU3_HOST_FINALIZE=1: calls finalizePythonInterpreter() after fmi3FreeInstance and dlcloses
 * the library (by default it does neither: the guard must leave a clean exit by itself).
 */
#include <dlfcn.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

typedef void *fmi3Instance;
typedef void *fmi3InstanceEnvironment;
typedef uint32_t fmi3ValueReference;
typedef double fmi3Float64;
typedef bool fmi3Boolean;
typedef const char *fmi3String;
typedef enum { fmi3OK, fmi3Warning, fmi3Discard, fmi3Error, fmi3Fatal } fmi3Status;
typedef void (*fmi3LogMessageCallback)(fmi3InstanceEnvironment, fmi3Status, fmi3String, fmi3String);

typedef fmi3Instance (*InstantiateModelExchange)(fmi3String, fmi3String, fmi3String, fmi3Boolean, fmi3Boolean,
                                                 fmi3InstanceEnvironment, fmi3LogMessageCallback);
typedef fmi3Status (*EnterInitializationMode)(fmi3Instance, fmi3Boolean, fmi3Float64, fmi3Float64, fmi3Boolean,
                                              fmi3Float64);
typedef fmi3Status (*Simple)(fmi3Instance);
typedef fmi3Status (*SetFloat64)(fmi3Instance, const fmi3ValueReference[], size_t, const fmi3Float64[], size_t);
typedef fmi3Status (*UpdateDiscreteStates)(fmi3Instance, fmi3Boolean *, fmi3Boolean *, fmi3Boolean *, fmi3Boolean *,
                                           fmi3Boolean *, fmi3Float64 *);
typedef fmi3Status (*Count)(fmi3Instance, size_t *);
typedef fmi3Status (*Array)(fmi3Instance, fmi3Float64[], size_t);
typedef fmi3Status (*SetArray)(fmi3Instance, const fmi3Float64[], size_t);
typedef fmi3Status (*SetTime)(fmi3Instance, fmi3Float64);
typedef fmi3Status (*Completed)(fmi3Instance, fmi3Boolean, fmi3Boolean *, fmi3Boolean *);
typedef void (*FreeInstance)(fmi3Instance);

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env;
    fprintf(stderr, "[%d %s] %s\n", (int)status, category ? category : "", message ? message : "");
}

static void *sym(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (!p) { fprintf(stderr, "missing symbol %s\n", name); exit(3); }
    return p;
}

#define CHECK(call, what) do { fmi3Status s_ = (call); if (s_ > fmi3Warning) { \
    fprintf(stderr, "%s failed with status %d\n", what, (int)s_); return 4; } } while (0)

int main(int argc, char **argv) {
    if (argc < 8) {
        fprintf(stderr, "usage: %s LIB TOKEN RESOURCE_PATH STEPS STEP_SIZE INPUT_VR INPUT_VALUE\n", argv[0]);
        return 2;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    InstantiateModelExchange instantiate = (InstantiateModelExchange)sym(lib, "fmi3InstantiateModelExchange");
    EnterInitializationMode enter = (EnterInitializationMode)sym(lib, "fmi3EnterInitializationMode");
    Simple exit_init = (Simple)sym(lib, "fmi3ExitInitializationMode");
    Simple continuous = (Simple)sym(lib, "fmi3EnterContinuousTimeMode");
    Simple terminate = (Simple)sym(lib, "fmi3Terminate");
    SetFloat64 set = (SetFloat64)sym(lib, "fmi3SetFloat64");
    UpdateDiscreteStates update = (UpdateDiscreteStates)sym(lib, "fmi3UpdateDiscreteStates");
    Count n_states = (Count)sym(lib, "fmi3GetNumberOfContinuousStates");
    Array get_states = (Array)sym(lib, "fmi3GetContinuousStates");
    Array get_derivatives = (Array)sym(lib, "fmi3GetContinuousStateDerivatives");
    SetArray set_states = (SetArray)sym(lib, "fmi3SetContinuousStates");
    SetTime set_time = (SetTime)sym(lib, "fmi3SetTime");
    Completed completed = (Completed)sym(lib, "fmi3CompletedIntegratorStep");
    FreeInstance free_instance = (FreeInstance)sym(lib, "fmi3FreeInstance");

    fmi3Instance c = instantiate("host", argv[2], argv[3], false, false, NULL, logger);
    if (!c) { fprintf(stderr, "fmi3InstantiateModelExchange failed\n"); return 4; }
    int steps = atoi(argv[4]);
    double h = atof(argv[5]);
    int input_vr = atoi(argv[6]);
    double input_value = atof(argv[7]);
    if (input_vr >= 0) {
        fmi3ValueReference vr = (fmi3ValueReference)input_vr;
        CHECK(set(c, &vr, 1, &input_value, 1), "fmi3SetFloat64");
    }
    size_t n = 0;
    CHECK(n_states(c, &n), "fmi3GetNumberOfContinuousStates");
    double *x = calloc(n ? n : 1, sizeof *x), *dx = calloc(n ? n : 1, sizeof *dx);
    CHECK(enter(c, false, 0.0, 0.0, true, steps * h), "fmi3EnterInitializationMode");
    CHECK(exit_init(c), "fmi3ExitInitializationMode");
    fmi3Boolean again = true, stop = false, nominals = false, values = false, next_defined = false;
    fmi3Float64 next = 0;
    for (int round = 0; again && round < 100; round++)   /* the initial event iteration (3.2.2) */
        CHECK(update(c, &again, &stop, &nominals, &values, &next_defined, &next), "fmi3UpdateDiscreteStates");
    if (again || stop) { fprintf(stderr, "the event iteration did not end\n"); return 5; }
    CHECK(continuous(c), "fmi3EnterContinuousTimeMode");
    CHECK(get_states(c, x, n), "fmi3GetContinuousStates");
    for (int k = 0; k < steps; k++) {
        CHECK(get_derivatives(c, dx, n), "fmi3GetContinuousStateDerivatives");
        for (size_t i = 0; i < n; i++) x[i] = x[i] + h * dx[i];
        CHECK(set_time(c, (k + 1) * h), "fmi3SetTime");       /* t_k = k*h */
        CHECK(set_states(c, x, n), "fmi3SetContinuousStates");
        fmi3Boolean event = true, end = true;
        CHECK(completed(c, true, &event, &end), "fmi3CompletedIntegratorStep");
        if (event || end) { fprintf(stderr, "fmi3CompletedIntegratorStep: unexpected out-arguments\n"); return 5; }
        for (size_t i = 0; i < n; i++) printf(i ? " %.17g" : "%.17g", x[i]);
        printf("\n");
    }
    CHECK(terminate(c), "fmi3Terminate");
    free_instance(c);
    if (getenv("FMU3_HOST_FINALIZE")) {
        void (*finalize)(void) = (void (*)(void))dlsym(lib, "finalizePythonInterpreter");
        if (finalize) finalize();
        dlclose(lib);
    }
    free(x);
    free(dx);
    return 0;
}
