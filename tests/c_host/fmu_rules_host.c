/* A careless C host for the guard test: calls that break the FMI 2.0 rules, and the statuses
 * they return, one "what = status" line each.
 * Usage: fmu_rules_host LIB GUID RESOURCE_URI VR_DA1 VR_W1 VR_U */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>

typedef void *C;
typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*alloc)(size_t, size_t);
    void (*free)(void *);
    void *step_finished;
    void *env;
} Callbacks;

static void logger(void *env, const char *name, int status, const char *cat, const char *msg, ...) {
    fprintf(stderr, "[%d] %s: %s\n", status, name, msg);
}

static void *sym(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (!p) { fprintf(stderr, "missing %s\n", name); exit(3); }
    return p;
}

int main(int argc, char **argv) {
    if (argc != 7) return 2;
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
    unsigned da1 = (unsigned)atoi(argv[4]), w1 = (unsigned)atoi(argv[5]), u = (unsigned)atoi(argv[6]);
    C (*inst)(const char *, int, const char *, const char *, const Callbacks *, int, int) = sym(lib, "fmi2Instantiate");
    int (*setup)(C, int, double, double, int, double) = sym(lib, "fmi2SetupExperiment");
    int (*enter)(C) = sym(lib, "fmi2EnterInitializationMode");
    int (*exit_)(C) = sym(lib, "fmi2ExitInitializationMode");
    int (*step)(C, double, double, int) = sym(lib, "fmi2DoStep");
    int (*get)(C, const unsigned *, size_t, double *) = sym(lib, "fmi2GetReal");
    int (*set)(C, const unsigned *, size_t, const double *) = sym(lib, "fmi2SetReal");
    int (*term)(C) = sym(lib, "fmi2Terminate");
    int (*deser)(C, const char *, size_t, void **) = sym(lib, "fmi2DeSerializeFMUstate");
    void (*freei)(C) = sym(lib, "fmi2FreeInstance");
    Callbacks cb = {logger, calloc, free, NULL, NULL};
    C c = inst("careless", 1, argv[2], argv[3], &cb, 0, 1);
    if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 4; }
    double v = 0.5;
    unsigned bad = 999999;
    printf("doStep before init = %d\n", step(c, 0.0, 0.1, 1));
    setup(c, 0, 0.0, 0.0, 0, 0.0);
    enter(c);
    exit_(c);
    printf("getReal unknown vr = %d\n", get(c, &bad, 1, &v));
    v = 5.0;
    printf("setReal Da1 after init = %d\n", set(c, &da1, 1, &v));
    printf("setReal output = %d\n", set(c, &w1, 1, &v));
    v = 0.5;
    printf("setReal u = %d\n", set(c, &u, 1, &v));
    printf("doStep = %d\n", step(c, 0.0, 0.1, 1));
    void *state = NULL;
    printf("deserialize garbage = %d\n", deser(c, "not a state at all, not at all", 30, &state));
    term(c);
    printf("doStep after terminate = %d\n", step(c, 0.1, 0.1, 1));
    printf("getReal after terminate = %d\n", get(c, &w1, 1, &v));
    freei(c);
    void (*finalize)(void) = (void (*)(void))dlsym(lib, "finalizePythonInterpreter");
    if (finalize) finalize();
    dlclose(lib);
    return 0;
}
