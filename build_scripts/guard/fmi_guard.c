/* fmi_guard: the FMI 2.0 co-simulation rules, enforced in front of pythonfmu's binary.
 *
 * Every FMU of this project ships this library as binaries/linux64/<id>.so and pythonfmu's
 * own binary beside it as <id>.pythonfmu.so. Each FMI call is checked here first, against
 * the standard's table of which function is allowed in which state, and against the
 * variables' types, ranges and when each may be set (read at fmi2Instantiate from
 * resources/fmi_guard.txt, written at build time from the final modelDescription.xml by
 * the same rule the Python layer applies without a guard: fmi_unguarded.set_rule).
 * A call that breaks a rule returns fmi2Error with a logged message naming the function,
 * the state or the value reference, and changes nothing. Then the call goes to pythonfmu:
 *
 *  - pythonfmu 0.7.0 turns every Python exception into fmi2Fatal and has no way to return
 *    fmi2Error, so the models log configuration errors (category logStatusError) and return
 *    normally; a call during which an error was logged returns fmi2Error here;
 *  - a Real output read as NaN is fmi2Error (never NaN with fmi2OK);
 *  - FMU states are wrapped: a pointer that is not a live state of this library, a state of
 *    another FMU (GUID), and serialized bytes that are truncated, foreign or corrupt
 *    (magic, GUID, length, CRC-32) are fmi2Error before pythonfmu sees them;
 *  - after fmi2Fatal no call reaches pythonfmu again (its instance holds dangling Python
 *    pointers then): every later call is fmi2Error, fmi2FreeInstance frees only this side;
 *  - fmi2GetBooleanStatus(fmi2Terminated) is answered here: these models never end a
 *    simulation themselves (pythonfmu reports fmi2Terminated after every fmi2Discard);
 *  - the Python runtime (section below): in a host without libpython (a C/C++ program) the
 *    guard loads one itself, RTLD_GLOBAL, and gives the interpreter that library's home; each
 *    host thread gets one Python thread state, kept (pythonfmu would make and free one per
 *    call); the last fmi2FreeInstance takes this FMU's resources folder off sys.path and its
 *    modules out of sys.modules; pythonfmu's interpreter state is finalized before pythonfmu's
 *    own exit-time destructors run (at exit or when this library is unloaded), so no host needs
 *    to call finalizePythonInterpreter() (still exported and forwarded, for hosts that do).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <sys/stat.h>
#include <wchar.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* The FMI 2.0.1 types and function prototypes from the standard's own headers (fmi2/, 2-clause
 * BSD, Modelica Association; the copies fmpy ships): the functions defined below must match
 * their prototypes there, and the inner library's functions are reached through the
 * standard's function types. */
#include "fmi2Functions.h"

#define EXPORT __attribute__((visibility("default")))

/* -- states (FMI 2.0 co-simulation) and the functions allowed in each ------------------ */
enum {
    S_INSTANTIATED = 1, S_INIT = 2, S_STEP = 4, S_FAILED = 8, S_TERMINATED = 16, S_ERROR = 32, S_FATAL = 64
};
#define M_ALL (S_INSTANTIATED | S_INIT | S_STEP | S_FAILED | S_TERMINATED | S_ERROR)
#define M_GET (S_INIT | S_STEP | S_FAILED | S_TERMINATED | S_ERROR)
#define M_SET_REAL (S_INSTANTIATED | S_INIT | S_STEP)
#define M_SET_OTHER (S_INSTANTIATED | S_INIT | S_STEP)
#define M_STATUS (S_STEP | S_FAILED | S_TERMINATED)

static const char *state_name(int s) {
    switch (s) {
    case S_INSTANTIATED: return "instantiated";
    case S_INIT: return "initialization mode";
    case S_STEP: return "step mode (stepComplete)";
    case S_FAILED: return "stepFailed (after fmi2Discard)";
    case S_TERMINATED: return "terminated";
    case S_ERROR: return "error";
    case S_FATAL: return "fatal";
    }
    return "unknown";
}

/* -- the inner library (pythonfmu) -------------------------------------------------------- */
typedef struct {
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2SetDebugLoggingTYPE *SetDebugLogging;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInitializationMode;
    fmi2ExitInitializationModeTYPE *ExitInitializationMode;
    fmi2TerminateTYPE *Terminate;
    fmi2ResetTYPE *Reset;
    fmi2GetRealTYPE *GetReal;
    fmi2GetIntegerTYPE *GetInteger;
    fmi2GetBooleanTYPE *GetBoolean;
    fmi2GetStringTYPE *GetString;
    fmi2SetRealTYPE *SetReal;
    fmi2SetIntegerTYPE *SetInteger;
    fmi2SetBooleanTYPE *SetBoolean;
    fmi2SetStringTYPE *SetString;
    fmi2GetFMUstateTYPE *GetFMUstate;
    fmi2SetFMUstateTYPE *SetFMUstate;
    fmi2FreeFMUstateTYPE *FreeFMUstate;
    fmi2SerializedFMUstateSizeTYPE *SerializedFMUstateSize;
    fmi2SerializeFMUstateTYPE *SerializeFMUstate;
    fmi2DeSerializeFMUstateTYPE *DeSerializeFMUstate;
    fmi2DoStepTYPE *DoStep;
    void (*finalizePythonInterpreter)(void);
} Inner;

static void *inner_handle = NULL;
static Inner F;
static char inner_problem[1024] = "";

static int load_inner(void) {
    if (inner_handle) return 1;
    Dl_info info;
    if (!dladdr((void *)&load_inner, &info) || !info.dli_fname) {
        snprintf(inner_problem, sizeof inner_problem, "cannot find the guard's own file (dladdr)");
        return 0;
    }
    char path[4096];
    size_t n = strlen(info.dli_fname);
    if (n < 4 || n + 16 > sizeof path || strcmp(info.dli_fname + n - 3, ".so") != 0) {
        snprintf(inner_problem, sizeof inner_problem, "unexpected library name %s", info.dli_fname);
        return 0;
    }
    memcpy(path, info.dli_fname, n - 3);
    strcpy(path + n - 3, ".pythonfmu.so");
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        snprintf(inner_problem, sizeof inner_problem, "cannot load %s: %s", path, dlerror());
        return 0;
    }
#define SYM(field, name) do { *(void **)(&F.field) = dlsym(h, name); if (!F.field) { \
        snprintf(inner_problem, sizeof inner_problem, "%s lacks %s", path, name); dlclose(h); return 0; } } while (0)
    SYM(Instantiate, "fmi2Instantiate"); SYM(FreeInstance, "fmi2FreeInstance");
    SYM(SetDebugLogging, "fmi2SetDebugLogging"); SYM(SetupExperiment, "fmi2SetupExperiment");
    SYM(EnterInitializationMode, "fmi2EnterInitializationMode");
    SYM(ExitInitializationMode, "fmi2ExitInitializationMode");
    SYM(Terminate, "fmi2Terminate"); SYM(Reset, "fmi2Reset");
    SYM(GetReal, "fmi2GetReal"); SYM(GetInteger, "fmi2GetInteger"); SYM(GetBoolean, "fmi2GetBoolean");
    SYM(GetString, "fmi2GetString"); SYM(SetReal, "fmi2SetReal"); SYM(SetInteger, "fmi2SetInteger");
    SYM(SetBoolean, "fmi2SetBoolean"); SYM(SetString, "fmi2SetString");
    SYM(GetFMUstate, "fmi2GetFMUstate"); SYM(SetFMUstate, "fmi2SetFMUstate");
    SYM(FreeFMUstate, "fmi2FreeFMUstate"); SYM(SerializedFMUstateSize, "fmi2SerializedFMUstateSize");
    SYM(SerializeFMUstate, "fmi2SerializeFMUstate"); SYM(DeSerializeFMUstate, "fmi2DeSerializeFMUstate");
    SYM(DoStep, "fmi2DoStep");
    *(void **)(&F.finalizePythonInterpreter) = dlsym(h, "finalizePythonInterpreter");
    inner_handle = h;
    return 1;
}

/* -- the Python runtime ------------------------------------------------------------------- */
/* pythonfmu's binary is not linked against libpython: it takes Python's symbols from the
 * process. A Python host has them; a C/C++ host has none unless it preloads a libpython, and
 * then fmi2Instantiate failed ("undefined symbol: _Py_NoneStruct"). So before pythonfmu is
 * loaded, the guard makes sure a libpython is in the global scope, loading one itself
 * (RTLD_GLOBAL) where the process has none, in this order:
 *   1. the file named by $CSTR_FMU_LIBPYTHON;
 *   2. the libpython the FMU was built with (`libpython PATH` in fmi_guard.txt);
 *   3. the sonames of the CPython versions the FMUs run on (3.9-3.13; the built one first).
 * An interpreter that is not initialized yet gets the home of the library found (the prefix
 * holding lib/pythonX.Y/os.py) unless $PYTHONHOME is set, so it never takes the standard
 * library of another Python found first on PATH. */
#define LIBPYTHON_ENV "CSTR_FMU_LIBPYTHON"

typedef struct {
    int (*IsInitialized)(void);
    void *(*ThisThreadState)(void);          /* PyGILState_GetThisThreadState */
    int (*Ensure)(void);                     /* PyGILState_Ensure (returns an enum) */
    void (*Release)(int);
    void *(*SaveThread)(void);
    void (*RestoreThread)(void *);
    const char *(*GetVersion)(void);
    void (*SetPythonHome)(const wchar_t *);
    wchar_t *(*DecodeLocale)(const char *, size_t *);
    void *(*DictNew)(void);                  /* PyDict_New */
    void *(*RunString)(const char *, int, void *, void *);   /* PyRun_String */
    void (*DecRef)(void *);                  /* Py_DecRef */
    int (*ExceptionMatches)(void *);         /* PyErr_ExceptionMatches */
    void **KeyboardInterrupt;                /* &PyExc_KeyboardInterrupt */
    void (*ErrPrint)(void);                  /* PyErr_Print */
    void (*ErrClear)(void);                  /* PyErr_Clear */
    void (*SetInterrupt)(void);              /* PyErr_SetInterrupt */
    void (*ClearState)(void *);              /* PyThreadState_Clear */
    void (*DeleteCurrent)(void);             /* PyThreadState_DeleteCurrent */
} PyApi;

static PyApi PY;
static int py_ready = 0;
static unsigned py_generation = 1;           /* bumped when the interpreter is finalized */
static char py_problem[2048] = "";
static char py_warning[2048] = "";          /* said once, by the first instance */
static char py_loaded_name[1024] = "";
static char py_home[4096] = "";
static wchar_t py_home_w[4096];

static int py_bind(void *scope) {
#define PYSYM(field, name) (*(void **)(&PY.field) = dlsym(scope, name))
    if (!PYSYM(IsInitialized, "Py_IsInitialized")) return 0;
    PYSYM(ThisThreadState, "PyGILState_GetThisThreadState"); PYSYM(Ensure, "PyGILState_Ensure");
    PYSYM(Release, "PyGILState_Release"); PYSYM(SaveThread, "PyEval_SaveThread");
    PYSYM(RestoreThread, "PyEval_RestoreThread"); PYSYM(GetVersion, "Py_GetVersion");
    PYSYM(SetPythonHome, "Py_SetPythonHome"); PYSYM(DecodeLocale, "Py_DecodeLocale");
    PYSYM(DictNew, "PyDict_New"); PYSYM(RunString, "PyRun_String"); PYSYM(DecRef, "Py_DecRef");
    PYSYM(ExceptionMatches, "PyErr_ExceptionMatches"); PYSYM(KeyboardInterrupt, "PyExc_KeyboardInterrupt");
    PYSYM(ErrPrint, "PyErr_Print"); PYSYM(ErrClear, "PyErr_Clear"); PYSYM(SetInterrupt, "PyErr_SetInterrupt");
    PYSYM(ClearState, "PyThreadState_Clear"); PYSYM(DeleteCurrent, "PyThreadState_DeleteCurrent");
    return PY.ThisThreadState && PY.Ensure && PY.Release && PY.SaveThread && PY.RestoreThread && PY.GetVersion
        && PY.DictNew && PY.RunString && PY.DecRef && PY.ExceptionMatches && PY.KeyboardInterrupt
        && PY.ErrPrint && PY.ErrClear && PY.SetInterrupt;
}

/* "3.11" of "3.11.7 (main, ...)" */
static void py_version(char *out, size_t n) {
    const char *v = PY.GetVersion ? PY.GetVersion() : "";
    size_t k = 0;
    int dots = 0;
    for (; v[k] && k + 1 < n; k++) {
        if (v[k] == '.' && ++dots == 2) break;
        if (v[k] != '.' && (v[k] < '0' || v[k] > '9')) break;
        out[k] = v[k];
    }
    out[k] = 0;
}

static int is_dir(const char *p) { struct stat st; return stat(p, &st) == 0 && S_ISDIR(st.st_mode); }
static int is_file(const char *p) { struct stat st; return stat(p, &st) == 0 && S_ISREG(st.st_mode); }

/* The home (prefix) of the libpython that holds Py_IsInitialized: the nearest folder above the
 * library with lib/pythonX.Y/os.py and lib/pythonX.Y/lib-dynload. "" if there is none. */
static void py_find_home(void) {
    Dl_info info;
    char ver[16], dir[4096], probe[4200];
    py_home[0] = 0;
    if (!dladdr(*(void **)&PY.IsInitialized, &info) || !info.dli_fname) return;
    py_version(ver, sizeof ver);
    if (!ver[0] || strlen(info.dli_fname) >= sizeof dir) return;
    strcpy(dir, info.dli_fname);
    for (int up = 0; up < 4; up++) {
        char *slash = strrchr(dir, '/');
        if (!slash) return;
        *slash = 0;                                   /* dir is now one level higher */
        const char *prefix = dir[0] ? dir : "/";
        snprintf(probe, sizeof probe, "%s/lib/python%s/os.py", dir, ver);
        if (!is_file(probe)) continue;
        snprintf(probe, sizeof probe, "%s/lib/python%s/lib-dynload", dir, ver);
        if (!is_dir(probe)) continue;
        snprintf(py_home, sizeof py_home, "%s", prefix);
        return;
    }
}

static int py_try(const char *what, char *tried, size_t n) {
    void *h = dlopen(what, RTLD_NOW | RTLD_GLOBAL);
    size_t k = strlen(tried);
    if (!h) {
        const char *e = dlerror();
        snprintf(tried + k, n - k, "%s%s (%s)", k ? "; " : "", what, e ? e : "not found");
        return 0;
    }
    if (!py_bind(h)) {                                /* a library, but not a libpython we can use */
        snprintf(tried + k, n - k, "%s%s (no Py_IsInitialized/PyGILState API)", k ? "; " : "", what);
        return 0;
    }
    snprintf(py_loaded_name, sizeof py_loaded_name, "%s", what);
    return 1;                                         /* never unloaded: libpython cannot be */
}

/* Make sure a libpython is in the global scope; on failure py_problem says what was tried. */
static int py_load(const char *built_with) {
    if (py_ready) return 1;
    if (!py_bind(RTLD_DEFAULT)) {
        char tried[1536] = "";
        const char *env = getenv(LIBPYTHON_ENV);
        int ok = 0;
        if (env && env[0]) ok = py_try(env, tried, sizeof tried);
        else snprintf(tried, sizeof tried, "$%s (not set)", LIBPYTHON_ENV);
        int env_failed = env && env[0] && !ok;
        if (!ok && built_with && built_with[0]) ok = py_try(built_with, tried, sizeof tried);
        static const char *sonames[] = {"libpython3.13.so.1.0", "libpython3.12.so.1.0", "libpython3.11.so.1.0",
                                        "libpython3.10.so.1.0", "libpython3.9.so.1.0"};
        const char *base = built_with ? strrchr(built_with, '/') : NULL;
        base = base ? base + 1 : built_with;
        if (!ok && base && base[0]) ok = py_try(base, tried, sizeof tried);   /* its soname, on the search path */
        for (size_t i = 0; !ok && i < sizeof sonames / sizeof *sonames; i++)
            if (!base || strcmp(base, sonames[i]) != 0) ok = py_try(sonames[i], tried, sizeof tried);
        if (ok && env_failed)
            snprintf(py_warning, sizeof py_warning, "$%s = %s could not be loaded; took %s instead (tried: %s)",
                     LIBPYTHON_ENV, env, py_loaded_name, tried);
        if (!ok) {
            snprintf(py_problem, sizeof py_problem,
                     "this process has no libpython and none could be loaded; tried: %s. Set %s to the path "
                     "of a shared libpython of CPython 3.9-3.13 (e.g. `python3 -c \"import sysconfig; "
                     "print(sysconfig.get_config_var('LIBDIR'))\"`/libpython3.X.so.1.0)", tried, LIBPYTHON_ENV);
            return 0;
        }
    }
    if (!PY.IsInitialized()) {
        py_find_home();
        const char *user = getenv("PYTHONHOME");
        if (py_home[0] && !(user && user[0]) && PY.SetPythonHome) {
            if (mbstowcs(py_home_w, py_home, sizeof py_home_w / sizeof *py_home_w - 1) != (size_t)-1)
                PY.SetPythonHome(py_home_w);           /* kept alive: static */
        }
    }
    py_ready = 1;
    return 1;
}

/* One Python thread state per host thread, kept: a thread with none makes pythonfmu create and
 * destroy one in every FMI call (PyGILState_Ensure/Release). Taken once, then the GIL released;
 * pythonfmu's later PyGILState_Ensure calls find it and only take the GIL. Given back when the
 * thread ends (if the interpreter it belongs to still runs). */
typedef struct { unsigned generation; void *tstate; } Adopted;
static __thread unsigned adopted_generation = 0;
static pthread_key_t adopted_key;
static pthread_once_t adopted_once = PTHREAD_ONCE_INIT;
static int adopted_key_ok = 0;

static void adopted_release(void *p) {
    Adopted *a = p;
    /* Python's own thread-local pointer may already be gone (key destructors run in no
     * order): delete the state directly, not through PyGILState_Release */
    if (a && py_ready && a->generation == py_generation && PY.IsInitialized() && PY.ClearState && PY.DeleteCurrent) {
        PY.RestoreThread(a->tstate);
        PY.ClearState(a->tstate);
        PY.DeleteCurrent();                           /* and releases the GIL */
    }
    free(a);
}
static void adopted_init(void) { adopted_key_ok = pthread_key_create(&adopted_key, adopted_release) == 0; }

static void adopt_thread_slow(void) {
    if (!py_ready || !PY.IsInitialized()) return;
    if (PY.ThisThreadState()) { adopted_generation = py_generation; return; }   /* the host's own */
    pthread_once(&adopted_once, adopted_init);
    Adopted *a = malloc(sizeof *a);
    if (!a) return;
    a->generation = py_generation;
    PY.Ensure();                                      /* makes this thread's state, takes the GIL */
    a->tstate = PY.SaveThread();
    if (adopted_key_ok) {
        Adopted *old = pthread_getspecific(adopted_key);
        free(old);                                    /* of a finalized interpreter: nothing to give back */
        pthread_setspecific(adopted_key, a);
    }
    adopted_generation = py_generation;
}
static inline void adopt_thread(void) {
    if (adopted_generation != py_generation) adopt_thread_slow();
}

/* Python code run with two hex-encoded strings bound: _h (a folder) and _g (the GUID). The
 * host's other threads may import meanwhile (os.path.realpath lets them run): the code iterates
 * over copies of sys.modules and sys.path_importer_cache. */
static void py_run_with(const char *body, const char *dir, const char *guid) {
    if (!py_ready || !PY.IsInitialized()) return;
    char code[4096 + 8192 + 1024];
    char hex[8193], ghex[129];
    size_t n = strlen(dir), m = strlen(guid);
    if (2 * n >= sizeof hex || 2 * m >= sizeof ghex) return;
    for (size_t i = 0; i < n; i++) snprintf(hex + 2 * i, 3, "%02x", (unsigned char)dir[i]);
    for (size_t i = 0; i < m; i++) snprintf(ghex + 2 * i, 3, "%02x", (unsigned char)guid[i]);
    hex[2 * n] = 0;
    ghex[2 * m] = 0;
    snprintf(code, sizeof code, "exec(%s, {'_h': '%s', '_g': '%s'})\n", body, hex, ghex);
    int gil = PY.Ensure();
    void *globals = PY.DictNew();
    void *result = globals ? PY.RunString(code, 257 /* Py_file_input */, globals, globals) : NULL;
    if (result) {
        PY.DecRef(result);
    } else if (PY.ExceptionMatches(*PY.KeyboardInterrupt)) {
        /* a Ctrl-C that landed here is the host's, not the cleanup's: handed back to the
         * host's main thread as a new interrupt (printed and cleared, the host ended with
         * exit 0 and a KeyboardInterrupt traceback) */
        PY.ErrClear();
        PY.SetInterrupt();
    } else {
        PY.ErrPrint();                                /* a bug of this code: said, not kept */
    }
    if (globals) PY.DecRef(globals);
    PY.Release(gil);
}

/* The modules of this model (by GUID) imported by an earlier load in this process, kept out of
 * sys.modules between loads. pythonfmu 0.7.0 keeps a reference to the slave class of every
 * instance it makes and never releases it, so a model whose modules are imported afresh by every
 * load keeps one module tree alive per load (~125 KB measured, per load and free in a Python
 * host). Before an instantiation those modules go back into sys.modules (where no live FMU holds
 * the name), so pythonfmu finds them imported, as it did when nothing was ever cleaned up. */
#define GUARD_CACHE "sys.__dict__.setdefault(\"_cstr_fmu_guard_modules\", {}).setdefault(bytes.fromhex(_g).decode(), {})"

static void py_lend_modules(const char *dir, const char *guid) {
    py_run_with("'import sys\\n"
                "for k, m in list(" GUARD_CACHE ".items()):\\n"
                "    sys.modules.setdefault(k, m)\\n'", dir, guid);
}

/* After the last instance of this FMU is freed: its resources folder off sys.path (pythonfmu
 * put it first) and every module imported from it (or lent to it) out of sys.modules and the
 * importer cache; the modules are kept for the next load of the same model.
 * The strings go to Python as hex digits, so no path can break out of the string. */
static void py_forget_resources(const char *dir, const char *guid) {
    if (!dir[0]) return;
    py_run_with("'import os, sys\\n"
                "r = os.path.realpath(os.fsdecode(bytes.fromhex(_h)))\\n"
                "def under(p, tree):\\n"
                "    try:\\n"
                "        p = os.path.realpath(os.fspath(p))\\n"
                "    except (TypeError, ValueError, OSError):\\n"
                "        return False\\n"
                "    return p == r or (tree and p.startswith(r + os.sep))\\n"
                "sys.path[:] = [p for p in sys.path if not under(p, False)]\\n"
                "for k in [k for k in list(sys.path_importer_cache) if under(k, True)]:\\n"
                "    sys.path_importer_cache.pop(k, None)\\n"
                "kept = " GUARD_CACHE "\\n"
                "for k, m in list(sys.modules.items()):\\n"
                "    f = getattr(m, \"__file__\", None)\\n"
                "    if kept.get(k) is m or (isinstance(f, str) and under(f, True)):\\n"
                "        sys.modules.pop(k, None)\\n"
                "        kept.setdefault(k, m)\\n'", dir, guid);
}

/* Before pythonfmu's own exit-time destructors: pythonfmu 0.7.0 keeps its interpreter state in
 * a static shared_ptr, destroyed by an exit handler, and its ELF destructor (run later by
 * _dl_fini) assigns to it again: a read of freed memory. Registered (atexit, which for a shared
 * library runs at exit or when this library is unloaded, whichever comes first) after
 * pythonfmu's library is loaded, so it runs before pythonfmu's handlers. */
static void finalize_inner_state(void);
static int exit_hook_registered = 0;
static int inner_state_live = 0;            /* pythonfmu holds an interpreter state */
static int live_instances = 0;

/* -- the variables (resources/fmi_guard.txt) ---------------------------------------------- */
typedef struct {
    unsigned vr;
    char type;          /* R I B S E */
    unsigned rule_before, rule_step;   /* the rule refusing a set before / in step mode (0: none) */
    int has_min, has_max;
    double min, max;
    char name[128];
} Var;

typedef struct Guard {
    fmi2Component inner;
    int state;
    int worst;                          /* worst status logged by the model during this call */
    int live;
    fmi2CallbackFunctions host, mine;
    char name[256];
    char guid[64];
    char reason[512];                   /* why the instance is in error or fatal */
    char resdir[4096];                  /* the resources folder, a decoded path */
    char libpython[1024];               /* the libpython the FMU was built with ("" if unknown) */
    double last_time;
    Var *vars;
    size_t nvars;
    char rules[8][128];                 /* the rules' texts (r N TEXT), written by the build */
} Guard;

static const Var *find_var(const Guard *g, unsigned vr) {
    for (size_t i = 0; i < g->nvars; i++)
        if (g->vars[i].vr == vr) return &g->vars[i];
    return NULL;
}

/* The message goes out as the format string with every '%' doubled and no arguments: a host
 * that formats it (as the standard says) and one that prints it as it is both show the text. */
static void forward(Guard *g, fmi2String name, fmi2Status status, fmi2String category, const char *msg) {
    if (!g->host.logger) return;
    char out[2048];
    size_t k = 0;
    for (const char *p = msg ? msg : ""; *p && k + 2 < sizeof out; p++) {
        out[k++] = *p;
        if (*p == '%') out[k++] = '%';
    }
    out[k] = 0;
    g->host.logger(g->host.componentEnvironment, name, status, category, out);
}

static void glog(Guard *g, fmi2Status status, const char *fmt, ...) {
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (status >= fmi2Error) snprintf(g->reason, sizeof g->reason, "%s", msg);
    forward(g, g->name, status, status >= fmi2Error ? "logStatusError" : "logAll", msg);
}

static void guard_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                         fmi2String category, fmi2String message, ...) {
    Guard *g = (Guard *)env;
    if (!g) return;
    if ((int)status > g->worst) g->worst = status;
    if (status >= fmi2Error && message) snprintf(g->reason, sizeof g->reason, "%s", message);
    forward(g, name ? name : g->name, status, category, message);
}

static int read_rules(Guard *g, fmi2String resources) {
    const char *p = resources;
    if (!p) return 0;
    if (strncmp(p, "file://", 7) == 0) {
        p += 7;
        if (strncmp(p, "localhost/", 10) == 0) p += 9;
    } else if (strncmp(p, "file:", 5) == 0) {
        p += 5;
    }
    char path[4096];
    /* undo %XX escapes of the URI */
    size_t k = 0;
    for (; *p && k + 1 < sizeof path - 32; p++) {
        if (*p == '%' && p[1] && p[2]) {
            char hex[3] = {p[1], p[2], 0};
            path[k++] = (char)strtol(hex, NULL, 16);
            p += 2;
        } else {
            path[k++] = *p;
        }
    }
    path[k] = 0;
    while (k > 1 && path[k - 1] == '/') path[--k] = 0;
    snprintf(g->resdir, sizeof g->resdir, "%s", path);
    strcat(path, "/fmi_guard.txt");
    FILE *f = fopen(path, "r");
    if (!f) return 0;
    char line[512];
    size_t cap = 0;
    while (fgets(line, sizeof line, f)) {
        if (strncmp(line, "guid ", 5) == 0) {
            sscanf(line + 5, "%63s", g->guid);
        } else if (strncmp(line, "libpython ", 10) == 0) {
            snprintf(g->libpython, sizeof g->libpython, "%s", line + 10);
            g->libpython[strcspn(g->libpython, "\r\n")] = 0;
        } else if (line[0] == 'r' && line[1] == ' ') {
            unsigned n = 0;
            int at = 0;
            if (sscanf(line + 2, "%u %n", &n, &at) == 1 && n > 0 && n < sizeof g->rules / sizeof *g->rules) {
                snprintf(g->rules[n], sizeof g->rules[n], "%s", line + 2 + at);
                g->rules[n][strcspn(g->rules[n], "\r\n")] = 0;
            }
        } else if (line[0] == 'v' && line[1] == ' ') {
            if (g->nvars == cap) {
                cap = cap ? 2 * cap : 32;
                Var *nv = realloc(g->vars, cap * sizeof(Var));
                if (!nv) { fclose(f); return 0; }
                g->vars = nv;
            }
            Var *v = &g->vars[g->nvars];
            memset(v, 0, sizeof *v);
            char lo[64], hi[64];
            if (sscanf(line + 2, "%u %c %u %u %63s %63s %127s", &v->vr, &v->type, &v->rule_before,
                       &v->rule_step, lo, hi, v->name) != 7) continue;
            if (strcmp(lo, "-") != 0) { v->has_min = 1; v->min = strtod(lo, NULL); }
            if (strcmp(hi, "-") != 0) { v->has_max = 1; v->max = strtod(hi, NULL); }
            g->nvars++;
        }
    }
    fclose(f);
    return g->guid[0] != 0;
}

/* -- common checks ------------------------------------------------------------------------ */
static int allowed(Guard *g, int mask, const char *fn) {
    if (g->state == S_FATAL) {
        glog(g, fmi2Error, "%s: not allowed after fmi2Fatal (%s); only fmi2FreeInstance", fn, g->reason);
        return 0;
    }
    if (!(g->state & mask)) {
        glog(g, fmi2Error, "%s is not allowed in state %s%s%s", fn, state_name(g->state),
             g->state == S_ERROR && g->reason[0] ? "; the error was: " : "", g->state == S_ERROR ? g->reason : "");
        return 0;
    }
    return 1;
}

/* the status of a call that reached the model: an error it logged makes OK an error;
 * an error or a fatal status moves the instance to that state */
static fmi2Status settle(Guard *g, fmi2Status s) {
    if (s == fmi2OK && g->worst >= fmi2Error) s = fmi2Error;
    if (s == fmi2Fatal) g->state = S_FATAL;
    else if (s == fmi2Error) g->state = S_ERROR;
    return s;
}

#define GUARD(c) Guard *g = (Guard *)(c); if (!g || g->live != 0x5eed) return fmi2Error; g->worst = fmi2OK; adopt_thread()

static int check_vars(Guard *g, const char *fn, const fmi2ValueReference vr[], size_t n, char type, int setting) {
    if (n && !vr) { glog(g, fmi2Error, "%s: NULL value reference array", fn); return 0; }
    for (size_t i = 0; i < n; i++) {
        const Var *v = find_var(g, vr[i]);
        if (!v) {
            glog(g, fmi2Error, "%s: value reference %u is unknown", fn, vr[i]);
            return 0;
        }
        char want = v->type == 'E' ? 'I' : v->type;
        if (want != type) {
            glog(g, fmi2Error, "%s: value reference %u (%s) is of type %s", fn, vr[i], v->name,
                 v->type == 'R' ? "Real" : v->type == 'I' ? "Integer" : v->type == 'E' ? "Enumeration"
                 : v->type == 'B' ? "Boolean" : "String");
            return 0;
        }
        if (!setting) continue;
        /* the rule is the build's (fmi_unguarded.set_rule), one number per variable and mode */
        unsigned r = g->state == S_STEP ? v->rule_step : v->rule_before;
        if (r) {
            const char *rule = r < sizeof g->rules / sizeof *g->rules && g->rules[r][0] ? g->rules[r]
                                                                                       : "not settable";
            glog(g, fmi2Error, "%s: value reference %u (%s) is %s (state %s)", fn, vr[i], v->name, rule,
                 state_name(g->state));
            return 0;
        }
    }
    return 1;
}

static int check_range(Guard *g, const char *fn, const fmi2ValueReference vr[], size_t n, const double *rv,
                       const int *iv) {
    for (size_t i = 0; i < n; i++) {
        const Var *v = find_var(g, vr[i]);
        double x = rv ? rv[i] : (double)iv[i];
        if ((v->has_min && x < v->min) || (v->has_max && x > v->max)) {
            glog(g, fmi2Error, "%s: %s = %.17g is outside [%.17g, %.17g] (value reference %u)", fn, v->name, x,
                 v->has_min ? v->min : -INFINITY, v->has_max ? v->max : INFINITY, vr[i]);
            return 0;
        }
    }
    return 1;
}

/* -- wrapped FMU states ------------------------------------------------------------------- */
#define STATE_MAGIC 0x53545354u         /* "STST" */
typedef struct GState {
    uint32_t magic;
    char guid[64];
    int saved_state;
    fmi2FMUstate inner;
    struct GState *next;
} GState;
static GState *live_states = NULL;

static GState *find_state(void *p) {
    for (GState *s = live_states; s; s = s->next)
        if ((void *)s == p) return s;
    return NULL;
}

static void unlink_state(GState *s) {
    for (GState **pp = &live_states; *pp; pp = &(*pp)->next)
        if (*pp == s) { *pp = s->next; return; }
}

static uint32_t crc32(const unsigned char *p, size_t n) {
    uint32_t c = 0xffffffffu;
    for (size_t i = 0; i < n; i++) {
        c ^= p[i];
        for (int k = 0; k < 8; k++) c = (c >> 1) ^ (0xedb88320u & (0u - (c & 1u)));
    }
    return ~c;
}

#define SER_MAGIC "CSTRFMU1"
#define SER_HEADER (8 + 64 + 8 + 4)

/* -- the FMI functions -------------------------------------------------------------------- */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                                     const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                     fmi2Boolean loggingOn) {
    Guard *g = calloc(1, sizeof(Guard));
    if (!g) return NULL;
    g->live = 0x5eed;
    if (functions) g->host = *functions;
    snprintf(g->name, sizeof g->name, "%s", name ? name : "instance");
    if (type != fmi2CoSimulation) {
        glog(g, fmi2Error, "fmi2Instantiate: only co-simulation (fmi2CoSimulation) is supported");
        goto fail;
    }
    if (!read_rules(g, resources)) {
        glog(g, fmi2Error, "fmi2Instantiate: cannot read fmi_guard.txt in the resources location %s",
             resources ? resources : "(null)");
        goto fail;
    }
    if (!guid || strcmp(guid, g->guid) != 0) {
        glog(g, fmi2Error, "fmi2Instantiate: GUID %s does not match this FMU's %s", guid ? guid : "(null)", g->guid);
        goto fail;
    }
    if (!py_load(g->libpython)) {
        glog(g, fmi2Error, "fmi2Instantiate: %s", py_problem);
        goto fail;
    }
    if (py_warning[0]) {
        glog(g, fmi2Warning, "fmi2Instantiate: %s", py_warning);
        py_warning[0] = 0;
    }
    if (!load_inner()) {
        glog(g, fmi2Error, "fmi2Instantiate: %s", inner_problem);
        goto fail;
    }
    if (!exit_hook_registered && atexit(finalize_inner_state) == 0) exit_hook_registered = 1;
    adopt_thread();
    /* pythonfmu reads only "file://" and "%20" of the URI: give it the decoded folder so */
    char uri[4096 * 3 + 16];
    size_t k = 0;
    memcpy(uri, "file://", 7);
    k = 7;
    for (const char *q = g->resdir; *q && k + 4 < sizeof uri; q++) {
        if (*q == ' ') { memcpy(uri + k, "%20", 3); k += 3; } else uri[k++] = *q;
    }
    uri[k] = 0;
    g->mine = g->host;
    g->mine.logger = guard_logger;
    g->mine.componentEnvironment = g;
    if (live_instances == 0) py_lend_modules(g->resdir, g->guid);
    g->inner = F.Instantiate(name, type, guid, uri, &g->mine, visible, loggingOn);
    if (!g->inner) goto fail;
    inner_state_live = 1;
    live_instances++;
    adopt_thread();                         /* the first instance may have started the interpreter */
    g->state = S_INSTANTIATED;
    return g;
fail:
    free(g->vars);
    g->live = 0;
    free(g);
    return NULL;
}

EXPORT void fmi2FreeInstance(fmi2Component c) {
    Guard *g = (Guard *)c;
    if (!g || g->live != 0x5eed) return;
    adopt_thread();
    if (g->state != S_FATAL && g->inner) F.FreeInstance(g->inner);     /* after fatal: leak, never touch */
    if (g->inner && --live_instances == 0) py_forget_resources(g->resdir, g->guid);
    g->live = 0;
    free(g->vars);
    free(g);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi2SetDebugLogging")) return fmi2Error;
    return settle(g, F.SetDebugLogging(g->inner, on, n, cats));
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0,
                                      fmi2Boolean stopDef, fmi2Real t1) {
    GUARD(c);
    if (!allowed(g, S_INSTANTIATED, "fmi2SetupExperiment")) return fmi2Error;
    if (!isfinite(t0) || (stopDef && !(t1 >= t0)) || (tolDef && !(tol > 0 && tol < 1))) {
        glog(g, fmi2Error, "fmi2SetupExperiment: start %g, stop %g%s, tolerance %g%s: need a finite start, "
             "stop >= start, 0 < tolerance < 1", t0, t1, stopDef ? "" : " (undefined)", tol, tolDef ? "" : " (undefined)");
        return fmi2Error;
    }
    g->last_time = t0;
    return settle(g, F.SetupExperiment(g->inner, tolDef, tol, t0, stopDef, t1));
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    GUARD(c);
    if (!allowed(g, S_INSTANTIATED, "fmi2EnterInitializationMode")) return fmi2Error;
    fmi2Status s = settle(g, F.EnterInitializationMode(g->inner));
    if (s <= fmi2Warning) g->state = S_INIT;
    return s;
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    GUARD(c);
    if (!allowed(g, S_INIT, "fmi2ExitInitializationMode")) return fmi2Error;
    fmi2Status s = settle(g, F.ExitInitializationMode(g->inner));
    if (s <= fmi2Warning) g->state = S_STEP;
    return s;
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c) {
    GUARD(c);
    if (!allowed(g, S_STEP | S_FAILED, "fmi2Terminate")) return fmi2Error;
    fmi2Status s = settle(g, F.Terminate(g->inner));
    if (s <= fmi2Warning) g->state = S_TERMINATED;
    return s;
}

EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi2Reset")) return fmi2Error;
    fmi2Status s = settle(g, F.Reset(g->inner));
    if (s <= fmi2Warning) { g->state = S_INSTANTIATED; g->reason[0] = 0; }
    return s;
}

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    GUARD(c);
    if (!allowed(g, M_GET, "fmi2GetReal") || !check_vars(g, "fmi2GetReal", vr, n, 'R', 0)) return fmi2Error;
    fmi2Status s = F.GetReal(g->inner, vr, n, v);
    if (s == fmi2OK)
        for (size_t i = 0; i < n; i++)
            if (isnan(v[i])) {
                glog(g, fmi2Error, "fmi2GetReal: %s is NaN%s%s", find_var(g, vr[i])->name,
                     g->reason[0] ? "; the model's last error: " : "", g->reason);
                return fmi2Error;
            }
    return s == fmi2OK && g->worst >= fmi2Error ? fmi2Error : (s == fmi2Fatal ? settle(g, s) : s);
}

#define GETTER(NAME, T, CODE) \
EXPORT fmi2Status fmi2Get##NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n, T v[]) { \
    GUARD(c); \
    if (!allowed(g, M_GET, "fmi2Get" #NAME) || !check_vars(g, "fmi2Get" #NAME, vr, n, CODE, 0)) return fmi2Error; \
    fmi2Status s = F.Get##NAME(g->inner, vr, n, v); \
    return s == fmi2OK && g->worst >= fmi2Error ? fmi2Error : (s == fmi2Fatal ? settle(g, s) : s); \
}
GETTER(Integer, fmi2Integer, 'I')
GETTER(Boolean, fmi2Boolean, 'B')
GETTER(String, fmi2String, 'S')

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    GUARD(c);
    if (!allowed(g, M_SET_REAL, "fmi2SetReal") || !check_vars(g, "fmi2SetReal", vr, n, 'R', 1)
        || !check_range(g, "fmi2SetReal", vr, n, v, NULL)) return fmi2Error;
    return settle(g, F.SetReal(g->inner, vr, n, v));
}

EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    GUARD(c);
    if (!allowed(g, M_SET_OTHER, "fmi2SetInteger") || !check_vars(g, "fmi2SetInteger", vr, n, 'I', 1)
        || !check_range(g, "fmi2SetInteger", vr, n, NULL, v)) return fmi2Error;
    return settle(g, F.SetInteger(g->inner, vr, n, v));
}

EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    GUARD(c);
    if (!allowed(g, M_SET_OTHER, "fmi2SetBoolean") || !check_vars(g, "fmi2SetBoolean", vr, n, 'B', 1)) return fmi2Error;
    return settle(g, F.SetBoolean(g->inner, vr, n, v));
}

EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    GUARD(c);
    if (!allowed(g, M_SET_OTHER, "fmi2SetString") || !check_vars(g, "fmi2SetString", vr, n, 'S', 1)) return fmi2Error;
    for (size_t i = 0; i < n; i++)
        if (!v || !v[i]) { glog(g, fmi2Error, "fmi2SetString: NULL string for value reference %u", vr[i]); return fmi2Error; }
    return settle(g, F.SetString(g->inner, vr, n, v));
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi2GetFMUstate")) return fmi2Error;
    if (!state) { glog(g, fmi2Error, "fmi2GetFMUstate: NULL state pointer"); return fmi2Error; }
    GState *existing = find_state(*state);
    fmi2FMUstate inner = NULL;
    fmi2Status s = F.GetFMUstate(g->inner, &inner);
    s = settle(g, s);
    if (s > fmi2Warning) return s;
    if (existing && strcmp(existing->guid, g->guid) == 0) {       /* overwrite the given state */
        fmi2FMUstate old = existing->inner;
        F.FreeFMUstate(g->inner, &old);
        existing->inner = inner;
        existing->saved_state = g->state;
        return s;
    }
    GState *w = calloc(1, sizeof(GState));
    if (!w) { F.FreeFMUstate(g->inner, &inner); glog(g, fmi2Error, "fmi2GetFMUstate: out of memory"); return fmi2Error; }
    w->magic = STATE_MAGIC;
    snprintf(w->guid, sizeof w->guid, "%s", g->guid);
    w->saved_state = g->state;
    w->inner = inner;
    w->next = live_states;
    live_states = w;
    *state = w;
    return s;
}

static GState *checked_state(Guard *g, const char *fn, fmi2FMUstate state) {
    GState *w = find_state(state);
    if (!w) {
        glog(g, fmi2Error, "%s: %p is not a live FMU state of this FMU (foreign, freed or made up)", fn, state);
        return NULL;
    }
    if (strcmp(w->guid, g->guid) != 0) {
        glog(g, fmi2Error, "%s: the state belongs to another FMU (GUID %s, this FMU %s)", fn, w->guid, g->guid);
        return NULL;
    }
    return w;
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi2SetFMUstate")) return fmi2Error;
    GState *w = checked_state(g, "fmi2SetFMUstate", state);
    if (!w) return fmi2Error;
    int before = g->state;
    fmi2Status s = F.SetFMUstate(g->inner, w->inner);
    if (s == fmi2OK && g->worst >= fmi2Error) return fmi2Error;      /* the model refused it, unchanged */
    s = settle(g, s);
    if (s <= fmi2Warning) g->state = w->saved_state == S_FAILED ? S_STEP : w->saved_state;
    else if (s == fmi2Error) g->state = before;
    return s;
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi2FreeFMUstate")) return fmi2Error;
    if (!state) { glog(g, fmi2Error, "fmi2FreeFMUstate: NULL state pointer"); return fmi2Error; }
    if (!*state) return fmi2OK;
    GState *w = checked_state(g, "fmi2FreeFMUstate", *state);
    if (!w) return fmi2Error;
    fmi2FMUstate inner = w->inner;
    fmi2Status s = settle(g, F.FreeFMUstate(g->inner, &inner));
    unlink_state(w);
    w->magic = 0;
    free(w);
    *state = NULL;
    return s;
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi2SerializedFMUstateSize")) return fmi2Error;
    GState *w = checked_state(g, "fmi2SerializedFMUstateSize", state);
    if (!w || !size) return fmi2Error;
    size_t n = 0;
    fmi2Status s = settle(g, F.SerializedFMUstateSize(g->inner, w->inner, &n));
    if (s <= fmi2Warning) *size = n + SER_HEADER;
    return s;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi2SerializeFMUstate")) return fmi2Error;
    GState *w = checked_state(g, "fmi2SerializeFMUstate", state);
    if (!w) return fmi2Error;
    size_t n = 0;
    if (F.SerializedFMUstateSize(g->inner, w->inner, &n) != fmi2OK || !bytes || size != n + SER_HEADER) {
        glog(g, fmi2Error, "fmi2SerializeFMUstate: buffer of %zu bytes, the state needs %zu", size, n + SER_HEADER);
        return fmi2Error;
    }
    fmi2Status s = settle(g, F.SerializeFMUstate(g->inner, w->inner, bytes + SER_HEADER, n));
    if (s > fmi2Warning) return s;
    memcpy(bytes, SER_MAGIC, 8);
    memset(bytes + 8, 0, 64);
    memcpy(bytes + 8, g->guid, strlen(g->guid));
    uint64_t len = n;
    memcpy(bytes + 72, &len, 8);
    uint32_t crc = crc32((const unsigned char *)bytes + SER_HEADER, n);
    memcpy(bytes + 80, &crc, 4);
    return s;
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi2DeSerializeFMUstate")) return fmi2Error;
    if (!state || (!bytes && size)) { glog(g, fmi2Error, "fmi2DeSerializeFMUstate: NULL pointer"); return fmi2Error; }
    if (size < SER_HEADER || memcmp(bytes, SER_MAGIC, 8) != 0) {
        glog(g, fmi2Error, "fmi2DeSerializeFMUstate: %zu bytes are not a serialized state of this project's FMUs", size);
        return fmi2Error;
    }
    char guid[65] = {0}, want[64] = {0};
    memcpy(guid, bytes + 8, 64);
    memcpy(want, g->guid, strlen(g->guid));
    if (memcmp(bytes + 8, want, 64) != 0) {             /* the GUID, and zero padding after it */
        glog(g, fmi2Error, "fmi2DeSerializeFMUstate: the state belongs to another FMU (GUID %s, this FMU %s)", guid, g->guid);
        return fmi2Error;
    }
    uint64_t len;
    uint32_t crc;
    memcpy(&len, bytes + 72, 8);
    memcpy(&crc, bytes + 80, 4);
    if (len != size - SER_HEADER) {
        glog(g, fmi2Error, "fmi2DeSerializeFMUstate: truncated or padded (%zu bytes for a state of %llu)", size,
             (unsigned long long)(len + SER_HEADER));
        return fmi2Error;
    }
    if (crc32((const unsigned char *)bytes + SER_HEADER, (size_t)len) != crc) {
        glog(g, fmi2Error, "fmi2DeSerializeFMUstate: the state is corrupt (CRC-32 mismatch)");
        return fmi2Error;
    }
    fmi2FMUstate inner = NULL;
    fmi2Status s = settle(g, F.DeSerializeFMUstate(g->inner, bytes + SER_HEADER, (size_t)len, &inner));
    if (s > fmi2Warning) return s;
    GState *w = calloc(1, sizeof(GState));
    if (!w) return fmi2Error;
    w->magic = STATE_MAGIC;
    snprintf(w->guid, sizeof w->guid, "%s", g->guid);
    w->saved_state = S_STEP;
    w->inner = inner;
    w->next = live_states;
    live_states = w;
    *state = w;
    return s;
}

EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                               const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]) {
    GUARD(c);
    glog(g, fmi2Error, "fmi2GetDirectionalDerivative is not supported (providesDirectionalDerivative=false)");
    return fmi2Error;
}
EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                              const fmi2Integer order[], const fmi2Real v[]) {
    GUARD(c);
    glog(g, fmi2Error, "fmi2SetRealInputDerivatives is not supported (canInterpolateInputs=false)");
    return fmi2Error;
}
EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                               const fmi2Integer order[], fmi2Real v[]) {
    GUARD(c);
    glog(g, fmi2Error, "fmi2GetRealOutputDerivatives is not supported (maxOutputDerivativeOrder=0)");
    return fmi2Error;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    GUARD(c);
    if (!allowed(g, S_STEP, "fmi2DoStep")) return fmi2Error;
    fmi2Status s = F.DoStep(g->inner, t, h, noSetPrior);
    if (s == fmi2OK && g->worst >= fmi2Error) s = fmi2Discard;
    if (s <= fmi2Warning) { g->last_time = t + h; return s; }
    if (s == fmi2Discard) { g->last_time = t; g->state = S_FAILED; return s; }
    return settle(g, s);
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c) {
    GUARD(c);
    glog(g, fmi2Error, "fmi2CancelStep is not allowed in state %s (fmi2DoStep never returns fmi2Pending)",
         state_name(g->state));
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) {
    GUARD(c);
    if (!allowed(g, M_STATUS, "fmi2GetStatus")) return fmi2Error;
    glog(g, fmi2Warning, "fmi2GetStatus: no asynchronous steps (fmi2DoStep never returns fmi2Pending)");
    return fmi2Discard;
}
EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    GUARD(c);
    if (!allowed(g, M_STATUS, "fmi2GetRealStatus")) return fmi2Error;
    if (k != fmi2LastSuccessfulTime || !v) return fmi2Discard;
    *v = g->last_time;
    return fmi2OK;
}
EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) {
    GUARD(c);
    if (!allowed(g, M_STATUS, "fmi2GetIntegerStatus")) return fmi2Error;
    return fmi2Discard;
}
EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    GUARD(c);
    if (!allowed(g, M_STATUS, "fmi2GetBooleanStatus")) return fmi2Error;
    if (k != fmi2Terminated || !v) return fmi2Discard;
    *v = 0;                       /* these models never end the simulation themselves */
    return fmi2OK;
}
EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) {
    GUARD(c);
    if (!allowed(g, M_STATUS, "fmi2GetStringStatus")) return fmi2Error;
    return fmi2Discard;
}

static void finalize_inner_state(void) {
    if (!inner_handle || !inner_state_live || !F.finalizePythonInterpreter) return;
    inner_state_live = 0;
    F.finalizePythonInterpreter();          /* ends the interpreter if pythonfmu started it */
    if (py_ready && !PY.IsInitialized()) py_generation++;   /* every adopted thread state is gone */
}

/* When this library is unloaded, pythonfmu's goes too (it is loaded once per copy of this),
 * after its interpreter state is finalized (this destructor runs before the exit handler). */
__attribute__((destructor)) static void unload_inner(void) {
    if (inner_handle) {
        finalize_inner_state();
        dlclose(inner_handle);
        inner_handle = NULL;
    }
    if (adopted_key_ok) { pthread_key_delete(adopted_key); adopted_key_ok = 0; }
}

/* Not needed any more (the guard does it at exit or unload), kept for hosts that call it
 * after the last fmi2FreeInstance and before unloading the library. */
EXPORT void finalizePythonInterpreter(void) {
    finalize_inner_state();
}
