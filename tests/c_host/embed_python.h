/* embed_python.h: the C hosts (fmu_host.c, fmu3_host.c) as a host that embeds Python itself and
 * ends it before it frees the FMU's instance (as OMSimulator's models are destroyed at exit,
 * after Py_Finalize). With FMU_HOST_EMBED_PYTHON=LIBPYTHON the host loads that libpython
 * (RTLD_GLOBAL), initializes the interpreter and releases the GIL before it instantiates the FMU;
 * embed_python_end() finalizes the interpreter (before the host's fmi*Terminate/FreeInstance). */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>

static void *embedded_tstate = NULL;
static void *embedded_lib = NULL;

/* 0 if not asked for, 1 if Python runs, exits with 6 if it cannot */
static int embed_python_start(void) {
    const char *path = getenv("FMU_HOST_EMBED_PYTHON");
    if (!path || !path[0]) return 0;
    embedded_lib = dlopen(path, RTLD_NOW | RTLD_GLOBAL);
    void (*init)(int) = embedded_lib ? (void (*)(int))dlsym(embedded_lib, "Py_InitializeEx") : NULL;
    void *(*save)(void) = embedded_lib ? (void *(*)(void))dlsym(embedded_lib, "PyEval_SaveThread") : NULL;
    if (!init || !save) { fprintf(stderr, "cannot embed Python from %s: %s\n", path, dlerror()); exit(6); }
    init(0);
    embedded_tstate = save();
    return 1;
}

static void embed_python_end(void) {
    if (!embedded_lib) return;
    void (*restore)(void *) = (void (*)(void *))dlsym(embedded_lib, "PyEval_RestoreThread");
    int (*finalize)(void) = (int (*)(void))dlsym(embedded_lib, "Py_FinalizeEx");
    restore(embedded_tstate);
    fprintf(stderr, "Py_FinalizeEx: %d\n", finalize());
}
