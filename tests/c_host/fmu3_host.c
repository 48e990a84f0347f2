/* A minimal non-Python FMI 3.0 co-simulation host: loads an FMU's shared library with dlopen,
 * instantiates it (fmi3InstantiateCoSimulation), optionally sets one Float64 input, steps it N
 * times and prints the requested Float64 outputs after every step, with 17 significant digits.
 * The FMI 3.0 counterpart of fmu_host.c.
 *
 * usage: fmu3_host LIB.so INSTANTIATION_TOKEN RESOURCE_PATH STEPS STEP_SIZE INPUT_VR INPUT_VALUE VR...
 * (RESOURCE_PATH: the extracted resources folder, a native path; INPUT_VR < 0: no input is set)
 * It knows nothing of Python: our FMUs' library loads a libpython itself.
 * FMU3_HOST_FINALIZE=1: calls finalizePythonInterpreter() after fmi3FreeInstance and dlcloses
 * the library (by default it does neither: the guard must leave a clean exit by itself).
 * FMU3_HOST_ANY_OUT=1: takes fmi3DoStep's out-arguments as they come (pythonfmu3's bare binary
 * leaves eventHandlingNeeded and earlyReturn as they were); by default anything but false fails.
 * FMU_HOST_EMBED_PYTHON=LIBPYTHON: embeds Python and ends it before fmi3Terminate and
 * fmi3FreeInstance (embed_python.h); prints the status of fmi3Terminate to stderr.
 */
#include <dlfcn.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include "embed_python.h"

/* the few FMI 3.0 types this needs (fmi3PlatformTypes.h, fmi3FunctionTypes.h) */
typedef void *fmi3Instance;
typedef void *fmi3InstanceEnvironment;
typedef uint32_t fmi3ValueReference;
typedef double fmi3Float64;
typedef bool fmi3Boolean;
typedef const char *fmi3String;
typedef enum { fmi3OK, fmi3Warning, fmi3Discard, fmi3Error, fmi3Fatal } fmi3Status;
typedef void (*fmi3LogMessageCallback)(fmi3InstanceEnvironment, fmi3Status, fmi3String, fmi3String);
typedef void (*fmi3IntermediateUpdateCallback)(fmi3InstanceEnvironment, fmi3Float64, fmi3Boolean, fmi3Boolean,
                                               fmi3Boolean, fmi3Boolean, fmi3Boolean *, fmi3Float64 *);

typedef fmi3Instance (*InstantiateCoSimulation)(fmi3String, fmi3String, fmi3String, fmi3Boolean, fmi3Boolean,
                                                fmi3Boolean, fmi3Boolean, const fmi3ValueReference[], size_t,
                                                fmi3InstanceEnvironment, fmi3LogMessageCallback,
                                                fmi3IntermediateUpdateCallback);
typedef fmi3Status (*EnterInitializationMode)(fmi3Instance, fmi3Boolean, fmi3Float64, fmi3Float64, fmi3Boolean,
                                              fmi3Float64);
typedef fmi3Status (*Simple)(fmi3Instance);
typedef fmi3Status (*DoStep)(fmi3Instance, fmi3Float64, fmi3Float64, fmi3Boolean, fmi3Boolean *, fmi3Boolean *,
                             fmi3Boolean *, fmi3Float64 *);
typedef fmi3Status (*GetFloat64)(fmi3Instance, const fmi3ValueReference[], size_t, fmi3Float64[], size_t);
typedef fmi3Status (*SetFloat64)(fmi3Instance, const fmi3ValueReference[], size_t, const fmi3Float64[], size_t);
typedef void (*FreeInstance)(fmi3Instance);

/* not printf-style in FMI 3.0: the message is printed as it is */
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
    if (argc < 9) {
        fprintf(stderr, "usage: %s LIB TOKEN RESOURCE_PATH STEPS STEP_SIZE INPUT_VR INPUT_VALUE VR...\n", argv[0]);
        return 2;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    InstantiateCoSimulation instantiate = (InstantiateCoSimulation)sym(lib, "fmi3InstantiateCoSimulation");
    EnterInitializationMode enter = (EnterInitializationMode)sym(lib, "fmi3EnterInitializationMode");
    Simple exit_init = (Simple)sym(lib, "fmi3ExitInitializationMode");
    Simple terminate = (Simple)sym(lib, "fmi3Terminate");
    DoStep do_step = (DoStep)sym(lib, "fmi3DoStep");
    GetFloat64 get = (GetFloat64)sym(lib, "fmi3GetFloat64");
    SetFloat64 set = (SetFloat64)sym(lib, "fmi3SetFloat64");
    FreeInstance free_instance = (FreeInstance)sym(lib, "fmi3FreeInstance");

    int embedded = embed_python_start();
    fmi3Instance c = instantiate("host", argv[2], argv[3], false, false, false, false, NULL, 0, NULL, logger, NULL);
    if (!c) { fprintf(stderr, "fmi3InstantiateCoSimulation failed\n"); return 4; }

    int steps = atoi(argv[4]);
    double h = atof(argv[5]);
    int input_vr = atoi(argv[6]);
    double input_value = atof(argv[7]);
    int n = argc - 8;
    fmi3ValueReference *vrs = calloc((size_t)n, sizeof *vrs);
    double *values = calloc((size_t)n, sizeof *values);
    for (int i = 0; i < n; i++) vrs[i] = (fmi3ValueReference)atoi(argv[8 + i]);

    if (input_vr >= 0) {
        fmi3ValueReference vr = (fmi3ValueReference)input_vr;
        CHECK(set(c, &vr, 1, &input_value, 1), "fmi3SetFloat64");
    }
    CHECK(enter(c, false, 0.0, 0.0, true, steps * h), "fmi3EnterInitializationMode");
    CHECK(exit_init(c), "fmi3ExitInitializationMode");
    int any_out = getenv("FMU3_HOST_ANY_OUT") != NULL;
    for (int k = 0; k < steps; k++) {
        fmi3Boolean event = true, stop = true, early = true;
        fmi3Float64 reached = -1;
        CHECK(do_step(c, k * h, h, true, &event, &stop, &early, &reached), "fmi3DoStep");  /* t_k = k*h */
        if (!any_out && (event || stop || early)) { fprintf(stderr, "fmi3DoStep: unexpected out-arguments\n"); return 5; }
        CHECK(get(c, vrs, (size_t)n, values, (size_t)n), "fmi3GetFloat64");
        for (int i = 0; i < n; i++) printf(i ? " %.17g" : "%.17g", values[i]);
        printf(" %.17g\n", reached);
    }
    embed_python_end();
    fmi3Status terminated = terminate(c);
    if (embedded) fprintf(stderr, "fmi3Terminate: %d\n", (int)terminated);
    else CHECK(terminated, "fmi3Terminate");
    free_instance(c);
    if (getenv("FMU3_HOST_FINALIZE")) {
        void (*finalize)(void) = (void (*)(void))dlsym(lib, "finalizePythonInterpreter");
        if (finalize) finalize();
        dlclose(lib);
    }
    free(vrs);
    free(values);
    return 0;
}
