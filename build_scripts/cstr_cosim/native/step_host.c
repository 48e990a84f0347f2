/* `cstr-cosim bench`'s C host: loads an FMU's linux64 library with dlopen (nothing of Python
 * in this program: the FMU's library brings its own), instantiates it, initializes it and
 * times STEPS macro steps of fmi2SetReal(input) + fmi2DoStep + fmi2GetReal(outputs), the
 * calls the in-process floor makes through ctypes. Prints the seconds per step and the last
 * outputs (17 digits), then frees the instance.
 *
 * usage: step_host LIB GUID RESOURCE_URI STEPS STEP_SIZE INPUT_VR INPUT_VALUE OUT_VR1 OUT_VR2 */
#define _POSIX_C_SOURCE 199309L
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef struct {
    void (*logger)(void *, const char *, fmi2Status, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *componentEnvironment;
} fmi2CallbackFunctions;

static void logger(void *env, const char *name, fmi2Status status, const char *category, const char *message, ...) {
    (void)env;
    fprintf(stderr, "[%s %d %s] %s\n", name, (int)status, category, message);
}

static void *sym(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (!p) { fprintf(stderr, "step_host: %s lacks %s\n", "the library", name); exit(3); }
    return p;
}

int main(int argc, char **argv) {
    if (argc != 10) { fprintf(stderr, "usage: %s LIB GUID URI STEPS H IN_VR IN_VALUE OUT1 OUT2\n", argv[0]); return 2; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "step_host: %s\n", dlerror()); return 3; }
    fmi2Component (*inst)(const char *, int, const char *, const char *, const fmi2CallbackFunctions *, int, int) =
        sym(lib, "fmi2Instantiate");
    fmi2Status (*setup)(fmi2Component, int, double, double, int, double) = sym(lib, "fmi2SetupExperiment");
    fmi2Status (*enter)(fmi2Component) = sym(lib, "fmi2EnterInitializationMode");
    fmi2Status (*exit_init)(fmi2Component) = sym(lib, "fmi2ExitInitializationMode");
    fmi2Status (*step)(fmi2Component, double, double, int) = sym(lib, "fmi2DoStep");
    fmi2Status (*get)(fmi2Component, const fmi2ValueReference *, size_t, double *) = sym(lib, "fmi2GetReal");
    fmi2Status (*set)(fmi2Component, const fmi2ValueReference *, size_t, const double *) = sym(lib, "fmi2SetReal");
    void (*free_inst)(fmi2Component) = sym(lib, "fmi2FreeInstance");
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = inst("bench", 1, argv[2], argv[3], &cb, 0, 0);
    if (!c) { fprintf(stderr, "step_host: fmi2Instantiate failed\n"); return 4; }
    long n = atol(argv[4]);
    double h = atof(argv[5]), u = atof(argv[7]), y[2];
    fmi2ValueReference in = (fmi2ValueReference)atoi(argv[6]);
    fmi2ValueReference out[2] = {(fmi2ValueReference)atoi(argv[8]), (fmi2ValueReference)atoi(argv[9])};
    if (setup(c, 0, 0.0, 0.0, 0, 0.0) > fmi2Warning || enter(c) > fmi2Warning || set(c, &in, 1, &u) > fmi2Warning
        || exit_init(c) > fmi2Warning) { fprintf(stderr, "step_host: initialization failed\n"); return 4; }
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long k = 0; k < n; k++) {
        if (set(c, &in, 1, &u) > fmi2Warning || step(c, k * h, h, 1) > fmi2Warning || get(c, out, 2, y) > fmi2Warning) {
            fprintf(stderr, "step_host: step %ld failed\n", k);
            return 4;
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("%.9e %.17g %.17g\n", ((t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec)) / (double)n, y[0], y[1]);
    free_inst(c);
    return 0;
}
