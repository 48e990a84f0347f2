/* A minimal non-Python FMI 2.0 co-simulation host: loads an FMU's shared library with
 * dlopen, instantiates it, optionally sets one real input, steps it N times and prints
 * the requested real outputs after every step, with 17 significant digits.
 *
 * usage: fmu_host LIB.so GUID RESOURCE_URI STEPS STEP_SIZE INPUT_VR INPUT_VALUE VR...
 * (INPUT_VR < 0: no input is set)
 * It knows nothing of Python: our FMUs' library loads a libpython itself.
 * FMU_HOST_THREADS=N: the steps are made in N threads one after the other (a host whose
 * thread pool changes threads), each started and joined in turn.
 * FMU_HOST_TSTATE_ID=1: prints "python thread state id N" to stderr at the end (the id of
 * the thread state this thread gets: ids count every Python thread state ever made).
 * FMU_HOST_NO_FINALIZE=1: never calls finalizePythonInterpreter().
 * FMU_HOST_EMBED_PYTHON=LIBPYTHON: embeds Python and ends it before fmi2Terminate and
 * fmi2FreeInstance (embed_python.h); prints both statuses to stderr.
 */
#include <dlfcn.h>
#include <pthread.h>
#include <stdint.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "embed_python.h"

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Boolean;
typedef const char *fmi2String;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef struct {
    void (*logger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

typedef fmi2Component (*Instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                     const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
typedef fmi2Status (*SetupExperiment)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean, fmi2Real);
typedef fmi2Status (*Simple)(fmi2Component);
typedef fmi2Status (*DoStep)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
typedef fmi2Status (*RealIO)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *);
typedef void (*FreeInstance)(fmi2Component);

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    (void)env;
    fprintf(stderr, "[%s %d %s] ", name, (int)status, category);
    va_start(args, message);
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}

static void *sym(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (!p) { fprintf(stderr, "missing symbol %s\n", name); exit(3); }
    return p;
}

typedef struct {
    fmi2Component c;
    DoStep do_step;
    RealIO get_real;
    fmi2ValueReference *vrs;
    double *values;
    int n;
    double h;
    int begin, end, failed;
} Work;

static int run_steps(Work *w) {
    for (int k = w->begin; k < w->end; k++) {
        fmi2Status s = w->do_step(w->c, k * w->h, w->h, 1);     /* t_k = k*h, never accumulated */
        if (s > fmi2Warning) { fprintf(stderr, "fmi2DoStep failed with status %d\n", (int)s); return w->failed = 1; }
        s = w->get_real(w->c, w->vrs, (size_t)w->n, w->values);
        if (s > fmi2Warning) { fprintf(stderr, "fmi2GetReal failed with status %d\n", (int)s); return w->failed = 1; }
        for (int i = 0; i < w->n; i++) printf(i ? " %.17g" : "%.17g", w->values[i]);
        putchar('\n');
    }
    return 0;
}

static void *step_thread(void *p) { run_steps((Work *)p); return NULL; }

#define CHECK(call, what) do { fmi2Status s_ = (call); if (s_ > fmi2Warning) { \
    fprintf(stderr, "%s failed with status %d\n", what, (int)s_); return 4; } } while (0)

int main(int argc, char **argv) {
    if (argc < 9) {
        fprintf(stderr, "usage: %s LIB GUID RESOURCE_URI STEPS STEP_SIZE INPUT_VR INPUT_VALUE VR...\n", argv[0]);
        return 2;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    Instantiate instantiate = (Instantiate)sym(lib, "fmi2Instantiate");
    SetupExperiment setup = (SetupExperiment)sym(lib, "fmi2SetupExperiment");
    Simple enter = (Simple)sym(lib, "fmi2EnterInitializationMode");
    Simple exit_init = (Simple)sym(lib, "fmi2ExitInitializationMode");
    Simple terminate = (Simple)sym(lib, "fmi2Terminate");
    DoStep do_step = (DoStep)sym(lib, "fmi2DoStep");
    RealIO get_real = (RealIO)sym(lib, "fmi2GetReal");
    RealIO set_real = (RealIO)sym(lib, "fmi2SetReal");
    FreeInstance free_instance = (FreeInstance)sym(lib, "fmi2FreeInstance");

    int embedded = embed_python_start();
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("host", fmi2CoSimulation, argv[2], argv[3], &cb, 0, 0);
    if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 4; }

    int steps = atoi(argv[4]);
    double h = atof(argv[5]);
    int input_vr = atoi(argv[6]);
    double input_value = atof(argv[7]);
    int n = argc - 8;
    fmi2ValueReference *vrs = calloc((size_t)n, sizeof *vrs);
    double *values = calloc((size_t)n, sizeof *values);
    for (int i = 0; i < n; i++) vrs[i] = (fmi2ValueReference)atoi(argv[8 + i]);

    CHECK(setup(c, 0, 0.0, 0.0, 0, 0.0), "fmi2SetupExperiment");
    CHECK(enter(c), "fmi2EnterInitializationMode");
    if (input_vr >= 0) {
        fmi2ValueReference vr = (fmi2ValueReference)input_vr;
        CHECK(set_real(c, &vr, 1, &input_value), "fmi2SetReal");
    }
    CHECK(exit_init(c), "fmi2ExitInitializationMode");
    int threads = getenv("FMU_HOST_THREADS") ? atoi(getenv("FMU_HOST_THREADS")) : 0;
    Work w = {c, do_step, get_real, vrs, values, n, h, 0, 0, 0};
    if (threads <= 0) {
        w.end = steps;
        if (run_steps(&w)) return 4;
    } else {
        for (int t = 0; t < threads; t++) {
            pthread_t th;
            w.begin = w.end;
            w.end = (int)((long)steps * (t + 1) / threads);
            if (pthread_create(&th, NULL, step_thread, &w) != 0) { fprintf(stderr, "pthread_create\n"); return 5; }
            pthread_join(th, NULL);
            if (w.failed) return 4;
        }
    }
    if (getenv("FMU_HOST_TSTATE_ID")) {
        int (*ensure)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
        void (*release)(int) = (void (*)(int))dlsym(RTLD_DEFAULT, "PyGILState_Release");
        void *(*current)(void) = (void *(*)(void))dlsym(RTLD_DEFAULT, "PyThreadState_Get");
        uint64_t (*ident)(void *) = (uint64_t (*)(void *))dlsym(RTLD_DEFAULT, "PyThreadState_GetID");
        if (!ensure || !release || !current || !ident) { fprintf(stderr, "no Python in the process\n"); return 6; }
        int g = ensure();
        fprintf(stderr, "python thread state id %llu\n", (unsigned long long)ident(current()));
        release(g);
    }
    embed_python_end();
    fmi2Status terminated = terminate(c);
    free_instance(c);
    if (embedded) fprintf(stderr, "fmi2Terminate: %d\n", (int)terminated);
    /* pythonfmu 0.7.0: finalize its interpreter state after the last fmi2FreeInstance and
     * before unloading, else its static destructors write into freed memory at exit */
    void (*finalize)(void) = (void (*)(void))dlsym(lib, "finalizePythonInterpreter");
    if (finalize && !getenv("FMU_HOST_NO_FINALIZE")) finalize();
    dlclose(lib);
    free(vrs);
    free(values);
    return 0;
}
