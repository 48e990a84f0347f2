/* guard_core.c: the guard's core, written once for the FMI 2.0 guard (fmi_guard.c) and the FMI 3.0
 * guard (fmi3_guard.c), each compiled together with this file (build_guard.sh); its interface is
 * guard_core.h. Nothing here depends on the FMI version: what does is in the Version a guard
 * describes itself with (guard_core.h).
 *
 *  - the inner library: pythonfmu's (or pythonfmu3's) binary beside this one, <id>.pythonfmu.so;
 *  - the Python runtime: a libpython loaded where the host has none, one Python thread state per
 *    host thread, the clean-up of sys.path/sys.modules after the last instance is freed, and the
 *    finalization of the inner library's interpreter state before its exit-time destructors;
 *  - the rules table (resources/fmi_guard.txt, written by build_scripts/cstr_cosim/fmu_build/build.py: guard_rules):
 *    the variables, their types, ranges and the rules on setting them;
 *  - the instance: its life (instantiation, free), the state machine's common checks, the guard's
 *    messages and the model's;
 *  - FMU states: wrapped (a registry of live pointers), and serialized with a header (magic,
 *    GUID, length, CRC-32, the state machine state it was taken in).
 * Everything not declared in guard_core.h is static; with -fvisibility=hidden only the FMI
 * functions (and finalizePythonInterpreter) leave the library.
 */
#define _GNU_SOURCE
#include "guard_core.h"

#include <dlfcn.h>
#include <errno.h>
#include <pthread.h>
#include <sys/stat.h>
#include <wchar.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* -- the inner library -------------------------------------------------------------------- */
/* The file is the guard's own name with ".so" replaced by ".pythonfmu.so"; its functions are the
 * version's (Version.syms), all required. */
static void *inner_handle = NULL;
static char inner_problem[1024] = "";
static void (*inner_finalize)(void) = NULL;   /* the inner finalizePythonInterpreter, if any */

static void *open_inner(char *path, size_t size) {
    Dl_info info;
    if (!dladdr((void *)&open_inner, &info) || !info.dli_fname) {
        snprintf(inner_problem, sizeof inner_problem, "cannot find the guard's own file (dladdr)");
        return NULL;
    }
    size_t n = strlen(info.dli_fname);
    if (n < 4 || n + 16 > size || strcmp(info.dli_fname + n - 3, ".so") != 0) {
        snprintf(inner_problem, sizeof inner_problem, "unexpected library name %s", info.dli_fname);
        return NULL;
    }
    memcpy(path, info.dli_fname, n - 3);
    strcpy(path + n - 3, ".pythonfmu.so");
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h) snprintf(inner_problem, sizeof inner_problem, "cannot load %s: %s", path, dlerror());
    return h;
}

static int load_inner(const Version *v) {
    if (inner_handle) return 1;
    char path[4096];
    void *h = open_inner(path, sizeof path);
    if (!h) return 0;
    for (size_t i = 0; i < v->nsyms; i++) {
        if (!(*v->syms[i].slot = dlsym(h, v->syms[i].name))) {
            snprintf(inner_problem, sizeof inner_problem, "%s lacks %s", path, v->syms[i].name);
            dlclose(h);
            return 0;
        }
    }
    *(void **)(&inner_finalize) = dlsym(h, "finalizePythonInterpreter");
    inner_handle = h;
    return 1;
}

/* -- the Python runtime ------------------------------------------------------------------- */
/* pythonfmu's binary (and pythonfmu3's) is not linked against libpython: it takes Python's
 * symbols from the process. A Python host has them; a C/C++ host has none unless it preloads a
 * libpython, and then fmi2Instantiate failed ("undefined symbol: _Py_NoneStruct"). So before
 * the inner library is loaded, the guard makes sure a libpython is in the global scope, loading one itself
 * (RTLD_GLOBAL) where the process has none, in this order:
 *   1. the file named by $CSTR_FMU_LIBPYTHON;
 *   2. the libpython the FMU was built with (`libpython PATH` in fmi_guard.txt);
 *   3. the sonames of the CPython versions the FMUs run on (3.9-3.13; the built one first).
 * A library that loads but is not a CPython of those versions (no Py_IsInitialized/PyGILState
 * API, or another version) is unloaded and said, and the next is tried; a process whose own
 * libpython is of another version is refused, saying so.
 * An interpreter that is not initialized yet gets the home of the library found (the prefix
 * holding lib/pythonX.Y/os.py) unless $PYTHONHOME is set, so it never takes the standard
 * library of another Python found first on PATH. */
#define LIBPYTHON_ENV "CSTR_FMU_LIBPYTHON"
#define PY_MINOR_MIN 9                       /* the CPython 3.x versions the FMUs run on */
#define PY_MINOR_MAX 13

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
    int (*DictSetItemString)(void *, const char *, void *);  /* PyDict_SetItemString */
    void *(*GetBuiltins)(void);              /* PyEval_GetBuiltins (borrowed) */
    /* Py_CompileString and PyEval_EvalCode, not PyRun_String: PyRun_String records a
     * KeyboardInterrupt that leaves it in the interpreter's _Py_UnhandledKeyboardInterrupt, and
     * Py_RunMain then ends the process by SIGINT after it has exited by its own status (a host
     * that handled the Ctrl-C and exited 130 ended -2: measured, 4 in 300 Ctrl-Cs) */
    void *(*CompileString)(const char *, const char *, int);  /* Py_CompileString */
    void *(*EvalCode)(void *, void *, void *);   /* PyEval_EvalCode */
    void (*DecRef)(void *);                  /* Py_DecRef */
    int (*ExceptionMatches)(void *);         /* PyErr_ExceptionMatches */
    void **KeyboardInterrupt;                /* &PyExc_KeyboardInterrupt */
    void (*ErrPrint)(void);                  /* PyErr_Print */
    void (*ErrClear)(void);                  /* PyErr_Clear */
    void (*SetInterrupt)(void);              /* PyErr_SetInterrupt */
    void (*ClearState)(void *);              /* PyThreadState_Clear */
    void (*DeleteCurrent)(void);             /* PyThreadState_DeleteCurrent */
    int (*IsFinalizing)(void);               /* Py_IsFinalizing (3.13) or _Py_IsFinalizing; optional */
    int (*GILCheck)(void);                   /* PyGILState_Check; optional */
    void *(*GetModuleDict)(void);            /* PyImport_GetModuleDict; optional */
    void *(*DictGetItemString)(void *, const char *);   /* PyDict_GetItemString; optional */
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
    PYSYM(DictNew, "PyDict_New"); PYSYM(DecRef, "Py_DecRef");
    PYSYM(DictSetItemString, "PyDict_SetItemString"); PYSYM(GetBuiltins, "PyEval_GetBuiltins");
    PYSYM(CompileString, "Py_CompileString"); PYSYM(EvalCode, "PyEval_EvalCode");
    PYSYM(ExceptionMatches, "PyErr_ExceptionMatches"); PYSYM(KeyboardInterrupt, "PyExc_KeyboardInterrupt");
    PYSYM(ErrPrint, "PyErr_Print"); PYSYM(ErrClear, "PyErr_Clear"); PYSYM(SetInterrupt, "PyErr_SetInterrupt");
    PYSYM(ClearState, "PyThreadState_Clear"); PYSYM(DeleteCurrent, "PyThreadState_DeleteCurrent");
    if (!PYSYM(IsFinalizing, "Py_IsFinalizing")) PYSYM(IsFinalizing, "_Py_IsFinalizing");
    PYSYM(GILCheck, "PyGILState_Check");
    PYSYM(GetModuleDict, "PyImport_GetModuleDict"); PYSYM(DictGetItemString, "PyDict_GetItemString");
    return PY.ThisThreadState && PY.Ensure && PY.Release && PY.SaveThread && PY.RestoreThread && PY.GetVersion
        && PY.DictNew && PY.DictSetItemString && PY.GetBuiltins && PY.CompileString && PY.EvalCode && PY.DecRef && PY.ExceptionMatches && PY.KeyboardInterrupt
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

/* 1 if the bound library is a CPython the FMUs run on; else 0 and what it is in out (with the
 * file that holds it if `named`) */
static int py_version_ok(char *out, size_t n, int named) {
    char ver[16];
    py_version(ver, sizeof ver);
    int minor = -1;
    if (strncmp(ver, "3.", 2) == 0 && ver[2]) minor = atoi(ver + 2);
    if (minor >= PY_MINOR_MIN && minor <= PY_MINOR_MAX) return 1;
    Dl_info info;
    const char *file = named && dladdr(*(void **)&PY.IsInitialized, &info) && info.dli_fname && info.dli_fname[0]
        ? info.dli_fname : NULL;
    snprintf(out, n, "CPython %s%s%s%s; the FMUs run on CPython 3.%d-3.%d", ver[0] ? ver : "of an unknown version",
             file ? " (" : "", file ? file : "", file ? ")" : "", PY_MINOR_MIN, PY_MINOR_MAX);
    return 0;
}

/* The interpreter is running and not being finalized: only then may anything call into it.
 * A host that ends Python before it frees our instances (OMSimulator's Python API and CLI
 * destroy their models at process exit, after Py_Finalize) gets answers from the guard alone. */
static int py_alive(void) {
    return py_ready && PY.IsInitialized() && !(PY.IsFinalizing && PY.IsFinalizing());
}

/* A host's callback that can still be called when Python is gone: code of a loaded object that
 * is not Python's (no Py_IsInitialized in it: not libpython, not a python executable) and not a
 * ctypes/libffi trampoline (a Python function behind it; a closure in anonymous memory has no
 * object at all). */
static int callable_without_python(const void *fn) {
    Dl_info info;
    if (!fn || !dladdr(fn, &info) || !info.dli_fname || !info.dli_fname[0]) return 0;
    if (strstr(info.dli_fname, "libffi") || strstr(info.dli_fname, "_ctypes")) return 0;
    void *h = dlopen(info.dli_fname, RTLD_NOW | RTLD_NOLOAD);
    int python = h && dlsym(h, "Py_IsInitialized") != NULL;
    if (h) dlclose(h);
    return !python;
}

/* the host's logger may be called now (Python running or not started yet, or not Python's code) */
int logger_usable(const void *fn) {
    if (!fn) return 0;
    if (!py_ready || py_alive()) return 1;
    return callable_without_python(fn);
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
    char why[160] = "no Py_IsInitialized/PyGILState API";
    if (!py_bind(h) || !py_version_ok(why, sizeof why, 0)) {   /* a library, but not a libpython we can use */
        snprintf(tried + k, n - k, "%s%s (%s)", k ? "; " : "", what, why);
        memset(&PY, 0, sizeof PY);
        dlclose(h);                                   /* its symbols out of the global scope again */
        return 0;
    }
    snprintf(py_loaded_name, sizeof py_loaded_name, "%s", what);
    return 1;                                         /* never unloaded: libpython cannot be */
}

/* Make sure a libpython is in the global scope; on failure py_problem says what was tried. */
static int py_load(const char *built_with) {
    if (py_ready) return 1;
    if (py_bind(RTLD_DEFAULT)) {
        char why[1280];
        if (!py_version_ok(why, sizeof why, 1)) {   /* the process's own: named by its file */
            snprintf(py_problem, sizeof py_problem, "this process runs %s", why);
            return 0;
        }
    } else {
        char tried[1536] = "";
        const char *env = getenv(LIBPYTHON_ENV);
        int ok = 0;
        if (env && env[0]) ok = py_try(env, tried, sizeof tried);
        else snprintf(tried, sizeof tried, "$%s (not set)", LIBPYTHON_ENV);
        int env_failed = env && env[0] && !ok;
        if (!ok && built_with && built_with[0]) ok = py_try(built_with, tried, sizeof tried);
        const char *base = built_with ? strrchr(built_with, '/') : NULL;
        base = base ? base + 1 : built_with;
        if (!ok && base && base[0]) ok = py_try(base, tried, sizeof tried);   /* its soname, on the search path */
        for (int minor = PY_MINOR_MAX; !ok && minor >= PY_MINOR_MIN; minor--) {
            char soname[32];
            snprintf(soname, sizeof soname, "libpython3.%d.so.1.0", minor);
            if (!base || strcmp(base, soname) != 0) ok = py_try(soname, tried, sizeof tried);
        }
        if (ok && env_failed)
            snprintf(py_warning, sizeof py_warning, "$%s = %s could not be loaded; took %s instead (tried: %s)",
                     LIBPYTHON_ENV, env, py_loaded_name, tried);
        if (!ok) {
            snprintf(py_problem, sizeof py_problem,
                     "this process has no libpython and none could be loaded; tried: %s. Set %s to the path "
                     "of a shared libpython of CPython 3.%d-3.%d (e.g. `python3 -c \"import sysconfig; "
                     "print(sysconfig.get_config_var('LIBDIR'))\"`/libpython3.X.so.1.0)", tried, LIBPYTHON_ENV,
                     PY_MINOR_MIN, PY_MINOR_MAX);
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
    if (a && a->generation == py_generation && py_alive() && PY.ClearState && PY.DeleteCurrent) {
        PY.RestoreThread(a->tstate);
        PY.ClearState(a->tstate);
        PY.DeleteCurrent();                           /* and releases the GIL */
    }
    free(a);
}
static void adopted_init(void) { adopted_key_ok = pthread_key_create(&adopted_key, adopted_release) == 0; }

static void adopt_thread_slow(void) {
    if (!py_alive()) return;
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
    if (!py_alive()) return;
    char code[4096 + 8192 + 1024];
    char hex[8193], ghex[129];
    size_t n = strlen(dir), m = strlen(guid);
    if (2 * n >= sizeof hex || 2 * m >= sizeof ghex) return;
    for (size_t i = 0; i < n; i++) snprintf(hex + 2 * i, 3, "%02x", (unsigned char)dir[i]);
    for (size_t i = 0; i < m; i++) snprintf(ghex + 2 * i, 3, "%02x", (unsigned char)guid[i]);
    hex[2 * n] = 0;
    ghex[2 * m] = 0;
    /* exec of a code object, never of a string: exec("...") runs through PyRun_StringFlags,
     * which leaves a KeyboardInterrupt that crosses it in _Py_UnhandledKeyboardInterrupt */
    snprintf(code, sizeof code, "exec(compile(%s, '<cstr fmu guard>', 'exec'), {'_h': '%s', '_g': '%s'})\n", body,
             hex, ghex);
    int gil = PY.Ensure();
    void *globals = PY.DictNew();
    void *builtins = globals ? PY.GetBuiltins() : NULL;
    void *compiled = builtins && PY.DictSetItemString(globals, "__builtins__", builtins) == 0
        ? PY.CompileString(code, "<cstr fmu guard>", 257 /* Py_file_input */) : NULL;
    void *result = compiled ? PY.EvalCode(compiled, globals, globals) : NULL;
    if (compiled) PY.DecRef(compiled);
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

/* The modules of each model, by GUID (FMI 2.0) or instantiationToken (FMI 3.0), kept in
 * sys._cstr_fmu_guard_modules = {guid: {name: module}} (one registry for every guard in the
 * process: each FMU's copy of this library has its own statics, Python has one sys.modules).
 *  - Two builds of one model (the same module names, different GUIDs) live in one process: each
 *    runs its own code. Before an instantiation, and before any call when another build's
 *    modules hold this one's names (its slave module in sys.modules is not its own), the guard
 *    claims the names: the other builds' modules of the same top-level names go out of
 *    sys.modules (they stay in their build's registry) and this build's go in, so
 *    pythonfmu's import (by name, through sys.modules) and a model's own imports at run time
 *    (e.g. `from .stability import ...` in a function) find this build's. Without it the
 *    second build imported nothing and ran the first's code. Claims are not atomic against a
 *    host thread running another build's Python code meanwhile (two builds of one model
 *    stepped in parallel threads, and a model that imports at run time).
 *  - One build loaded again: pythonfmu 0.7.0 keeps a reference to the slave class of every
 *    instance it makes and never releases it, so a model whose modules are imported afresh by
 *    every load keeps one module tree alive per load (~125 KB measured, per load and free in a
 *    Python host). Before an instantiation the kept modules go back into sys.modules (where
 *    the host holds no module of the name), so pythonfmu finds them imported.
 * After an instantiation (_k) every module imported from the resources folder (as pythonfmu
 * put it on sys.path: the module's file starts with it) is recorded as this build's. */
#define GUARD_REGISTRY "sys.__dict__.setdefault(\"_cstr_fmu_guard_modules\", {})"
#define GUARD_CACHE GUARD_REGISTRY ".setdefault(bytes.fromhex(_g).decode(), {})"
#define GUARD_CLAIM \
    "import os, sys\\n" \
    "me = bytes.fromhex(_g).decode()\\n" \
    "builds = " GUARD_REGISTRY "\\n" \
    "mine = builds.setdefault(me, {})\\n" \
    "r = os.fsdecode(bytes.fromhex(_h))\\n" \
    "if _k:\\n" \
    "    for k, m in list(sys.modules.items()):\\n" \
    "        f = getattr(m, \"__file__\", None)\\n" \
    "        if isinstance(f, str) and f.startswith(r + os.sep):\\n" \
    "            mine[k] = m\\n" \
    "try:\\n" \
    "    tops = {n[:-3] if n.endswith(\".py\") else n for n in os.listdir(r)}\\n" \
    "except OSError:\\n" \
    "    tops = set()\\n" \
    "tops |= {k.split(\".\")[0] for k in mine}\\n" \
    "for g, kept in list(builds.items()):\\n" \
    "    if g != me:\\n" \
    "        for k, m in list(kept.items()):\\n" \
    "            if k.split(\".\")[0] in tops and sys.modules.get(k) is m:\\n" \
    "                del sys.modules[k]\\n" \
    "for k, m in list(mine.items()):\\n" \
    "    sys.modules.setdefault(k, m)\\n"

/* The slave module in sys.modules after this build's last claim (compared, never dereferenced:
 * kept alive by the registry), and the interpreter it belongs to. */
static void *claimed_slave = NULL;
static unsigned claimed_generation = 0;

static void *py_slave_module(const char *slave) {
    if (!slave[0] || !PY.GetModuleDict || !PY.DictGetItemString || !py_alive()) return NULL;
    int gil = PY.Ensure();
    void *m = PY.DictGetItemString(PY.GetModuleDict(), slave);
    PY.Release(gil);
    return m;
}

/* keep: after an instantiation, record what it imported from the resources folder */
static void py_claim_modules(const char *dir, const char *guid, const char *slave, int keep) {
    if (!dir[0]) return;
    py_run_with(keep ? "'_k = 1\\n" GUARD_CLAIM "'" : "'_k = 0\\n" GUARD_CLAIM "'", dir, guid);
    claimed_slave = py_slave_module(slave);
    claimed_generation = py_generation;
}

/* before a call that reaches the model: claim the names if another build holds them now */
static void claim_modules(const char *dir, const char *guid, const char *slave) {
    if (!claimed_slave || !py_alive()) return;
    if (claimed_generation == py_generation && py_slave_module(slave) == claimed_slave) return;
    py_claim_modules(dir, guid, slave, 0);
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

/* Before the inner library's own exit-time destructors: pythonfmu 0.7.0 and pythonfmu3 0.3.4
 * both keep their interpreter state in a static shared_ptr, destroyed by an exit handler, and an
 * ELF destructor (run later by _dl_fini) assigns to it again: a read of freed memory (pythonfmu3's
 * PyState, when it is the last owner, also ends the interpreter in its own thread then, in the
 * middle of the exit). Registered (atexit, which for a shared library runs at exit or when this
 * library is unloaded, whichever comes first) after the inner library is loaded, so it runs
 * before its handlers; it drops the state through the inner finalizePythonInterpreter only if
 * an instantiation made one (inner_state_live), and then the static is empty when they run. */
static void finalize_inner_state(void);
static int exit_hook_registered = 0;
static int inner_state_live = 0;            /* the inner library holds an interpreter state */
static int live_instances = 0;

/* -- the variables (resources/fmi_guard.txt, the types in guard_core.h) ---------------------- */
const Var *find_var(const RuleTable *t, unsigned vr) {
    for (size_t i = 0; i < t->nvars; i++)
        if (t->vars[i].vr == vr) return &t->vars[i];
    return NULL;
}

static void free_rules(RuleTable *t) {
    free(t->vars);
    t->vars = NULL;
    t->nvars = 0;
}

static int hex_digit(char c) {
    return c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 : c >= 'A' && c <= 'F' ? c - 'A' + 10 : -1;
}

/* resources: FMI 2.0's fmuResourceLocation, a URI (uri = 1), or FMI 3.0's resourcePath, a native
 * path with a trailing separator (uri = 0; one given as a file: URI anyway is read as one).
 * The folder, decoded, into out; 0 and why (naming the fault) if it is none: a '%' not followed
 * by two hex digits, a %00 (a NUL would cut the path short), a path longer than out. */
static int resources_folder(const char *resources, int uri, char *out, size_t n, char *why, size_t wn) {
    const char *p = resources;
    if (!p) { snprintf(why, wn, "no resources location (NULL)"); return 0; }
    if (strncmp(p, "file:", 5) == 0) uri = 1;
    if (strncmp(p, "file://", 7) == 0) {
        p += 7;
        if (strncmp(p, "localhost/", 10) == 0) p += 9;
    } else if (strncmp(p, "file:", 5) == 0) {
        p += 5;
    }
    size_t k = 0;
    for (const char *q = p; *q; q++) {
        char c = *q;
        if (uri && c == '%') {                        /* undo a %XX escape of a URI */
            int hi = hex_digit(q[1]), lo = hi < 0 ? -1 : hex_digit(q[2]);
            if (lo < 0) {
                snprintf(why, wn, "the resources URI %s has a malformed escape at \"%.3s\" (a '%%' must be followed "
                         "by two hex digits)", resources, q);
                return 0;
            }
            if (hi == 0 && lo == 0) {
                snprintf(why, wn, "the resources URI %s has %%00 (a NUL byte cannot be part of a path)", resources);
                return 0;
            }
            c = (char)(hi * 16 + lo);
            q += 2;
        }
        if (k + 1 >= n) { snprintf(why, wn, "the resources location is longer than %zu bytes", n - 1); return 0; }
        out[k++] = c;
    }
    out[k] = 0;
    while (k > 1 && out[k - 1] == '/') out[--k] = 0;
    return 1;
}

/* the first line of the folder's file `name` (without its line end) into out, "" if none */
static void first_line(const char *dir, const char *name, char *out, size_t n) {
    char path[4096 + 64];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    out[0] = 0;
    FILE *f = fopen(path, "r");
    if (!f) return;
    if (!fgets(out, (int)n, f)) out[0] = 0;
    out[strcspn(out, "\r\n")] = 0;
    fclose(f);
}

/* The table of the FMU whose resources are given (see resources_folder); 0 and why on failure. */
static int read_rules(RuleTable *t, const char *resources, int uri, char *why, size_t wn) {
    if (!resources_folder(resources, uri, t->resdir, sizeof t->resdir - 32, why, wn)) return 0;
    if (strstr(t->resdir, "%20")) {     /* pythonfmu/pythonfmu3 turn every "%20" of their URI into a space */
        snprintf(why, wn, "the resources folder %s has \"%%20\" in its name, which pythonfmu reads as a space (it "
                 "would not find the model there): unzip the FMU into a folder without it", t->resdir);
        return 0;
    }
    char path[sizeof t->resdir];
    snprintf(path, sizeof path, "%s/fmi_guard.txt", t->resdir);
    FILE *f = fopen(path, "r");
    if (!f) {
        snprintf(why, wn, "cannot read %s (%s) in the resources location %s", path, strerror(errno), resources);
        return 0;
    }
    first_line(t->resdir, "slavemodule.txt", t->slave, sizeof t->slave);
    char line[512];
    size_t cap = 0;
    while (fgets(line, sizeof line, f)) {
        if (strncmp(line, "guid ", 5) == 0) {
            sscanf(line + 5, "%63s", t->guid);
        } else if (strncmp(line, "libpython ", 10) == 0) {
            snprintf(t->libpython, sizeof t->libpython, "%s", line + 10);
            t->libpython[strcspn(t->libpython, "\r\n")] = 0;
        } else if (strncmp(line, "me ", 3) == 0) {
            t->me = sscanf(line + 3, "%zu %zu", &t->n_states, &t->n_indicators) == 2;
        } else if (line[0] == 'r' && line[1] == ' ') {
            unsigned n = 0;
            int at = 0;
            if (sscanf(line + 2, "%u %n", &n, &at) == 1 && n > 0 && n < sizeof t->rules / sizeof *t->rules) {
                snprintf(t->rules[n], sizeof t->rules[n], "%s", line + 2 + at);
                t->rules[n][strcspn(t->rules[n], "\r\n")] = 0;
            }
        } else if (line[0] == 'v' && line[1] == ' ') {
            if (t->nvars == cap) {
                cap = cap ? 2 * cap : 32;
                Var *nv = realloc(t->vars, cap * sizeof(Var));
                if (!nv) { fclose(f); snprintf(why, wn, "out of memory reading %s", path); return 0; }
                t->vars = nv;
            }
            Var *v = &t->vars[t->nvars];
            memset(v, 0, sizeof *v);
            char lo[64], hi[64];
            if (sscanf(line + 2, "%u %c %u %u %63s %63s %127s", &v->vr, &v->type, &v->rule_before,
                       &v->rule_step, lo, hi, v->name) != 7) continue;
            if (strcmp(lo, "-") != 0) { v->has_min = 1; v->min = strtod(lo, NULL); }
            if (strcmp(hi, "-") != 0) { v->has_max = 1; v->max = strtod(hi, NULL); }
            t->nvars++;
        }
    }
    fclose(f);
    if (!t->guid[0]) snprintf(why, wn, "%s has no guid line", path);
    return t->guid[0] != 0;
}

/* -- the checks of a get or set against the table ------------------------------------------ */
/* Each logs why it refuses (an error) and returns 0; 1 if fine. `type` is the letter the
 * function handles; an Enumeration goes through the functions of the version's enum_as (FMI 2.0:
 * I, Integer; FMI 3.0: L, Int64). */
int check_vars(Guard *g, const char *fn, const unsigned vr[], size_t n, char type, int setting) {
    const RuleTable *t = &g->t;
    if (n && !vr) { glog(g, Error, "%s: NULL value reference array", fn); return 0; }
    for (size_t i = 0; i < n; i++) {
        const Var *v = find_var(t, vr[i]);
        if (!v) {
            glog(g, Error, "%s: value reference %u is unknown", fn, vr[i]);
            return 0;
        }
        char want = v->type == 'E' ? g->v->enum_as : v->type;
        if (want != type) {
            glog(g, Error, "%s: value reference %u (%s) is of type %s", fn, vr[i], v->name, g->v->type_name(v->type));
            return 0;
        }
        if (!setting) continue;
        /* the rule is the build's (fmi_unguarded.set_rule), one number per variable and mode */
        unsigned r = g->state & S_RUNNING ? v->rule_step : v->rule_before;
        if (r) {
            const char *rule = r < sizeof t->rules / sizeof *t->rules && t->rules[r][0] ? t->rules[r]
                                                                                       : "not settable";
            glog(g, Error, "%s: value reference %u (%s) is %s (state %s)", fn, vr[i], v->name, rule,
                 state_name(g, g->state));
            return 0;
        }
    }
    return 1;
}

/* the values compared as doubles, as the bounds are read (exact for the ranges our models declare) */
int check_range(Guard *g, const char *fn, const unsigned vr[], size_t n, const void *values, char kind) {
    for (size_t i = 0; i < n; i++) {
        const Var *v = find_var(&g->t, vr[i]);
        double x = kind == 'd' ? ((const double *)values)[i] : kind == 'i' ? (double)((const int32_t *)values)[i]
                 : kind == 'l' ? (double)((const int64_t *)values)[i] : (double)((const uint64_t *)values)[i];
        if ((v->has_min && x < v->min) || (v->has_max && x > v->max)) {
            glog(g, Error, "%s: %s = %.17g is outside [%.17g, %.17g] (value reference %u)", fn, v->name, x,
                 v->has_min ? v->min : -INFINITY, v->has_max ? v->max : INFINITY, vr[i]);
            return 0;
        }
    }
    return 1;
}

/* -- wrapped FMU states ------------------------------------------------------------------- */
/* A host gets a pointer to one of these, never the inner library's state: a pointer that is not
 * in this registry (foreign, freed, made up) or a state of another FMU (GUID) is refused before
 * the inner library could dereference it. */
typedef struct GState {
    uint32_t magic;
    char guid[64];
    int saved_state;                    /* the guard's state machine state when it was taken */
    void *inner;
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

static GState *new_state(const char *guid, int saved_state, void *inner) {
    GState *w = calloc(1, sizeof(GState));
    if (!w) return NULL;
    w->magic = GUARD_MAGIC;
    snprintf(w->guid, sizeof w->guid, "%s", guid);
    w->saved_state = saved_state;
    w->inner = inner;
    w->next = live_states;
    live_states = w;
    return w;
}

static void delete_state(GState *w) {
    unlink_state(w);
    w->magic = 0;
    free(w);
}

/* the live state of this FMU the pointer is, else NULL (said) */
static GState *checked_state(Guard *g, const char *fn, void *state) {
    GState *w = find_state(state);
    if (!w) {
        glog(g, Error, "%s: %p is not a live FMU state of this FMU (foreign, freed or made up)", fn, state);
        return NULL;
    }
    if (strcmp(w->guid, g->t.guid) != 0) {
        glog(g, Error, "%s: the state belongs to another FMU (GUID %s, this FMU %s)", fn, w->guid, g->t.guid);
        return NULL;
    }
    if (!(w->saved_state & g->modes)) {
        glog(g, Error, "%s: the state was taken in %s, which this instance's interface does not have (a "
             "co-simulation state into a Model Exchange instance, or the other way round)", fn,
             state_name(g, w->saved_state));
        return NULL;
    }
    return w;
}

static uint32_t crc32(const unsigned char *p, size_t n) {
    uint32_t c = 0xffffffffu;
    for (size_t i = 0; i < n; i++) {
        c ^= p[i];
        for (int k = 0; k < 8; k++) c = (c >> 1) ^ (0xedb88320u & (0u - (c & 1u)));
    }
    return ~c;
}

/* A serialized state: an 8-byte magic (the version's ser_magic), the GUID zero-padded to 64 bytes,
 * the length of the inner library's bytes (8), the CRC-32 (4) of all that follows it: the
 * guard's state machine state when the state was taken (4, as a state in memory keeps it), then
 * the inner library's bytes. */
#define SER_HEADER (8 + 64 + 8 + 4 + 4)

static void ser_write_header(unsigned char *bytes, const char *magic, const char *guid, size_t n, int saved_state) {
    memcpy(bytes, magic, 8);
    memset(bytes + 8, 0, 64);
    memcpy(bytes + 8, guid, strlen(guid));
    uint64_t len = n;
    memcpy(bytes + 72, &len, 8);
    int32_t saved = saved_state;
    memcpy(bytes + 84, &saved, 4);
    uint32_t crc = crc32(bytes + 84, n + 4);
    memcpy(bytes + 80, &crc, 4);
}

/* 1, the inner length in *len_out and the saved state in *saved_out if the header is this FMU's,
 * the bytes are intact and the saved state is one in which states are settable; else 0 (said) */
static int ser_check(Guard *g, const char *fn, const unsigned char *bytes, size_t size, size_t *len_out,
                     int *saved_out) {
    const char *magic = g->v->ser_magic, *guid = g->t.guid;
    int settable = g->v->settable;
    if (size < SER_HEADER || memcmp(bytes, magic, 8) != 0) {
        glog(g, Error, "%s: %zu bytes are not a serialized state of this project's FMUs", fn, size);
        return 0;
    }
    char found[65] = {0}, want[64] = {0};
    memcpy(found, bytes + 8, 64);
    memcpy(want, guid, strlen(guid));
    if (memcmp(bytes + 8, want, 64) != 0) {             /* the GUID, and zero padding after it */
        glog(g, Error, "%s: the state belongs to another FMU (GUID %s, this FMU %s)", fn, found, guid);
        return 0;
    }
    uint64_t len;
    uint32_t crc;
    int32_t saved;
    memcpy(&len, bytes + 72, 8);
    memcpy(&crc, bytes + 80, 4);
    memcpy(&saved, bytes + 84, 4);
    if (len != size - SER_HEADER) {
        glog(g, Error, "%s: truncated or padded (%zu bytes for a state of %llu)", fn, size,
             (unsigned long long)(len + SER_HEADER));
        return 0;
    }
    if (crc32(bytes + 84, (size_t)len + 4) != crc) {
        glog(g, Error, "%s: the state is corrupt (CRC-32 mismatch)", fn);
        return 0;
    }
    if (saved <= 0 || (saved & (saved - 1)) || !(saved & settable)) {
        glog(g, Error, "%s: the saved state machine state %d is none in which a state can be taken", fn, (int)saved);
        return 0;
    }
    *len_out = (size_t)len;
    *saved_out = saved;
    return 1;
}

/* -- an instantiation's share of the runtime ------------------------------------------------ */
/* pythonfmu and pythonfmu3 read only "file://" and "%20" of the resources URI: they get the
 * decoded folder so */
static void inner_uri(const char *dir, char *uri, size_t size) {
    size_t k = 7;
    memcpy(uri, "file://", 7);
    for (const char *q = dir; *q && k + 4 < size; q++) {
        if (*q == ' ') { memcpy(uri + k, "%20", 3); k += 3; } else uri[k++] = *q;
    }
    uri[k] = 0;
}

/* Before the inner instantiation: a libpython in the process, the inner library loaded (the
 * version's functions), the exit hook registered, this thread adopted and this model's modules
 * lent back. 0 and the reason in err on failure; a warning to say once goes to warn. */
static int runtime_before_instantiate(const RuleTable *t, const Version *v, char *err, size_t en,
                                      char *warn, size_t wn) {
    warn[0] = 0;
    if (py_ready && !py_alive() && (inner_state_live || PY.IsInitialized())) {
        snprintf(err, en, "this process's Python interpreter is finalized or being finalized: no model can be "
                 "instantiated any more");
        return 0;
    }
    if (!py_load(t->libpython)) {
        snprintf(err, en, "%s", py_problem);
        return 0;
    }
    if (py_warning[0]) {
        snprintf(warn, wn, "%s", py_warning);
        py_warning[0] = 0;
    }
    if (!load_inner(v)) {
        snprintf(err, en, "%s", inner_problem);
        return 0;
    }
    if (!exit_hook_registered && atexit(finalize_inner_state) == 0) exit_hook_registered = 1;
    adopt_thread();
    py_claim_modules(t->resdir, t->guid, t->slave, 0);
    return 1;
}

static void runtime_instantiated(const RuleTable *t) {
    inner_state_live = 1;
    live_instances++;
    adopt_thread();                         /* the first instance may have started the interpreter */
    py_claim_modules(t->resdir, t->guid, t->slave, 1);
}

/* Why an instance made in interpreter generation `gen` can no longer reach its model (NULL if it
 * can): pythonfmu would call into a finalized interpreter (SIGSEGV, measured in OMSimulator,
 * whose models are destroyed at process exit, after Py_Finalize). */
static const char *python_gone(unsigned gen) {
    if (!py_alive())
        return "this process's Python interpreter is finalized or being finalized (the host ended Python "
               "before it freed this instance)";
    if (gen != py_generation) return "the Python interpreter it ran in was finalized since";
    return NULL;
}

/* pythonfmu3 throws out of a failed instantiation (e.g. a model class it cannot find) from
 * within PyGILState_Ensure ... PyGILState_Release, so the calling thread keeps the GIL: at exit
 * its own interpreter thread then waits for it forever (a C host hung after its NULL, measured
 * with fmu3_host). Done for pythonfmu too (the same pattern cannot hurt). Called with what
 * py_holds_gil() said before the inner instantiation, after one that failed: gives it back. */
static int py_holds_gil(void) { return py_alive() && PY.GILCheck && PY.GILCheck(); }
static void py_release_kept_gil(int held_before) {
    if (!held_before && py_holds_gil()) PY.Release(1);      /* PyGILState_UNLOCKED: what Ensure gave */
}

/* after the inner instance is freed (or, after a fatal error, left alone) */
static void runtime_freed(const RuleTable *t) {
    if (--live_instances == 0) py_forget_resources(t->resdir, t->guid);
}

/* -- the end of the process or of this library ---------------------------------------------- */
static void finalize_inner_state(void) {
    if (!inner_handle || !inner_state_live || !inner_finalize) return;
    inner_state_live = 0;
    inner_finalize();                       /* ends the interpreter if the inner library started it */
    if (py_ready && !PY.IsInitialized()) py_generation++;   /* every adopted thread state is gone */
}

/* When this library is unloaded, the inner one goes too (it is loaded once per copy of this),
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
 * after the last instance is freed and before unloading the library. */
EXPORT void finalizePythonInterpreter(void) {
    finalize_inner_state();
}


/* ================================ the instance ============================================ */

/* -- messages ------------------------------------------------------------------------------- */
/* The guard's own: kept as the reason if an error, then to the host as the version says. */
void glog(Guard *g, Status status, const char *fmt, ...) {
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (status >= Error) snprintf(g->reason, sizeof g->reason, "%s", msg);
    g->v->say(g, status, msg);
}

/* The model's (the inner library's callback, before the version forwards it): the worst status
 * of the call, and an error's message as the reason. */
void guard_heard(Guard *g, Status status, const char *message) {
    if ((int)status > g->worst) g->worst = status;
    if (status >= Error && message) snprintf(g->reason, sizeof g->reason, "%s", message);
}

/* -- the state machine ------------------------------------------------------------------------ */
const char *state_name(const Guard *g, int state) {
    for (int i = 0; i < N_STATES; i++)
        if (state == 1 << i && g->v->state_names[i]) return g->v->state_names[i];
    return "unknown";
}

/* A refusal after an error or a fatal status names the error that led there, and keeps it as the
 * reason (later refusals do not nest their own messages into it). */
int allowed(Guard *g, int mask, const char *fn) {
    char kept[sizeof g->reason];
    const char *p = g->v->prefix;
    if (g->state == S_FATAL) {
        memcpy(kept, g->reason, sizeof kept);
        glog(g, Error, "%s: not allowed after %sFatal (%s); only %sFreeInstance", fn, p, kept, p);
        memcpy(g->reason, kept, sizeof kept);
        return 0;
    }
    if (!(g->state & mask)) {
        memcpy(kept, g->reason, sizeof kept);
        glog(g, Error, "%s is not allowed in state %s%s%s", fn, state_name(g, g->state),
             g->state == S_ERROR && kept[0] ? "; the error was: " : "", g->state == S_ERROR ? kept : "");
        if (g->state == S_ERROR) memcpy(g->reason, kept, sizeof kept);
        return 0;
    }
    return 1;
}

/* the status of a call that reached the model: an error it logged makes OK an error; an error
 * moves the instance to the error state, a fatal status to fatal */
Status settle(Guard *g, Status s) {
    if (s == OK && g->worst >= Error) s = Error;
    if (s == Fatal) g->state = S_FATAL;
    else if (s == Error) g->state = S_ERROR;
    return s;
}

/* a call of the state machine that reached the model: on success (OK or Warning) the instance is
 * in state `to`; back in Instantiated (a reset) it has no error to name */
Status moved(Guard *g, Status s, int to) {
    s = settle(g, s);
    if (s <= Warning) {
        g->state = to;
        if (to == S_INSTANTIATED) g->reason[0] = 0;
    }
    return s;
}

/* a get: an error logged during it is an error, but leaves the state as it was */
Status got(Guard *g, Status s) {
    return s == OK && g->worst >= Error ? Error : (s == Fatal ? settle(g, s) : s);
}

/* A call after the host ended Python (python_gone): answered here, never forwarded. Terminate is a
 * warning (there is nothing left to terminate), every other call an error. */
static Status orphaned(Guard *g, const char *fn, const char *why) {
    char terminate[32];
    snprintf(terminate, sizeof terminate, "%sTerminate", g->v->prefix);
    Status s = strcmp(fn, terminate) == 0 ? Warning : Error;
    glog(g, s, "%s: not forwarded to the model: %s", fn, why);
    return s;
}

Guard *guard_enter(void *c, const char *fn, Status *status) {
    Guard *g = c;
    *status = Error;
    if (!g || g->live != GUARD_MAGIC) return NULL;
    g->worst = OK;
    const char *gone = python_gone(g->generation);
    if (gone) {
        *status = orphaned(g, fn, gone);
        return NULL;
    }
    adopt_thread();
    claim_modules(g->t.resdir, g->t.guid, g->t.slave);
    return g;
}

/* -- the instance's life ------------------------------------------------------------------------ */
Guard *guard_new(size_t size, const Version *v, const char *name) {
    Guard *g = calloc(1, size);
    if (!g) return NULL;
    g->live = GUARD_MAGIC;
    g->v = v;
    g->modes = v->settable;
    snprintf(g->name, sizeof g->name, "%s", name ? name : "instance");
    return g;
}

void guard_discard(Guard *g) {
    free_rules(&g->t);
    g->live = 0;
    if (g->v->free_own) g->v->free_own(g);
    free(g);
}

Guard *guard_instantiate(Guard *g, const char *fn, const char *resources, const char *token, int state_first,
                         void *(*make)(Guard *g, const char *uri, void *ctx), void *ctx) {
    const Version *v = g->v;
    char why[8192];
    if (!read_rules(&g->t, resources, v->uri, why, sizeof why)) {
        glog(g, Error, "%s: %s", fn, why);
        goto fail;
    }
    if (!token || strcmp(token, g->t.guid) != 0) {
        glog(g, Error, "%s: %s %s does not match this FMU's %s", fn, v->token_word, token ? token : "(null)",
             g->t.guid);
        goto fail;
    }
    if ((g->modes & S_CONT) && !g->t.me) {      /* a Model Exchange instance (the version's modes) */
        glog(g, Error, "%s: this FMU is for co-simulation only (no <ModelExchange> in its modelDescription.xml)", fn);
        goto fail;
    }
    char err[2048], warn[2048];
    int ready = runtime_before_instantiate(&g->t, v, err, sizeof err, warn, sizeof warn);
    if (warn[0]) glog(g, Warning, "%s: %s", fn, warn);       /* said even if what follows fails */
    if (!ready) {
        glog(g, Error, "%s: %s", fn, err);
        goto fail;
    }
    char uri[4096 * 3 + 16];
    inner_uri(g->t.resdir, uri, sizeof uri);
    if (state_first) inner_state_live = 1;
    int held = py_holds_gil();
    g->inner = make(g, uri, ctx);
    if (!g->inner) {
        py_release_kept_gil(held);
        glog(g, Error, "%s: %s could not instantiate the model%s%s", fn, v->inner_name,
             g->reason[0] ? ": " : " (it said nothing)", g->reason);
        goto fail;
    }
    runtime_instantiated(&g->t);
    g->generation = py_generation;
    g->state = S_INSTANTIATED;
    return g;
fail:
    guard_discard(g);
    return NULL;
}

void guard_free(Guard *g, const char *fn) {
    if (!g || g->live != GUARD_MAGIC) return;
    const char *gone = python_gone(g->generation);
    if (gone) {
        glog(g, Warning, "%s: %s; the model's Python objects are left to the end of the process", fn, gone);
    } else {
        adopt_thread();
        claim_modules(g->t.resdir, g->t.guid, g->t.slave);
        if (g->state != S_FATAL && g->inner) g->v->free_instance(g->inner);   /* after fatal: leak, never touch */
    }
    if (g->inner) runtime_freed(&g->t);
    guard_discard(g);
}

/* -- FMU states --------------------------------------------------------------------------------- */
Status guard_get_state(Guard *g, const char *fn, void **state) {
    const Version *v = g->v;
    if (!allowed(g, g->modes, fn)) return Error;
    if (!state) { glog(g, Error, "%s: NULL state pointer", fn); return Error; }
    GState *existing = find_state(*state);
    void *inner = NULL;
    Status s = settle(g, v->get_state(g->inner, &inner));
    if (s > Warning) return s;
    if (existing && strcmp(existing->guid, g->t.guid) == 0) {       /* overwrite the given state */
        void *old = existing->inner;
        v->free_state(g->inner, &old);
        existing->inner = inner;
        existing->saved_state = g->state;
        return s;
    }
    GState *w = new_state(g->t.guid, g->state, inner);
    if (!w) { v->free_state(g->inner, &inner); glog(g, Error, "%s: out of memory", fn); return Error; }
    *state = w;
    return s;
}

Status guard_set_state(Guard *g, const char *fn, void *state) {
    if (!allowed(g, g->modes, fn)) return Error;
    GState *w = checked_state(g, fn, state);
    if (!w) return Error;
    int before = g->state;
    Status s = g->v->set_state(g->inner, w->inner);
    if (s == OK && g->worst >= Error) return Error;      /* the model refused it, unchanged */
    s = settle(g, s);
    if (s <= Warning) g->state = w->saved_state == S_FAILED ? S_STEP : w->saved_state;
    else if (s == Error) g->state = before;
    return s;
}

Status guard_free_state(Guard *g, const char *fn, void **state) {
    if (!allowed(g, g->modes, fn)) return Error;
    if (!state) { glog(g, Error, "%s: NULL state pointer", fn); return Error; }
    if (!*state) return OK;
    GState *w = checked_state(g, fn, *state);
    if (!w) return Error;
    void *inner = w->inner;
    Status s = settle(g, g->v->free_state(g->inner, &inner));
    delete_state(w);
    *state = NULL;
    return s;
}

Status guard_state_size(Guard *g, const char *fn, void *state, size_t *size) {
    if (!allowed(g, g->modes, fn)) return Error;
    GState *w = checked_state(g, fn, state);
    if (!w) return Error;
    if (!size) { glog(g, Error, "%s: NULL size pointer", fn); return Error; }
    size_t n = 0;
    Status s = settle(g, g->v->state_size(g->inner, w->inner, &n));
    if (s <= Warning) *size = n + SER_HEADER;
    return s;
}

Status guard_serialize(Guard *g, const char *fn, void *state, unsigned char *bytes, size_t size) {
    if (!allowed(g, g->modes, fn)) return Error;
    GState *w = checked_state(g, fn, state);
    if (!w) return Error;
    size_t n = 0;
    if (g->v->state_size(g->inner, w->inner, &n) != OK || !bytes || size != n + SER_HEADER) {
        glog(g, Error, "%s: buffer of %zu bytes, the state needs %zu", fn, size, n + SER_HEADER);
        return Error;
    }
    Status s = settle(g, g->v->serialize(g->inner, w->inner, bytes + SER_HEADER, n));
    if (s > Warning) return s;
    ser_write_header(bytes, g->v->ser_magic, g->t.guid, n, w->saved_state);
    return s;
}

Status guard_deserialize(Guard *g, const char *fn, const unsigned char *bytes, size_t size, void **state) {
    if (!allowed(g, g->modes, fn)) return Error;
    if (!state || (!bytes && size)) { glog(g, Error, "%s: NULL pointer", fn); return Error; }
    size_t len;
    int saved;
    if (!ser_check(g, fn, bytes, size, &len, &saved)) return Error;
    void *inner = NULL;
    Status s = settle(g, g->v->deserialize(g->inner, bytes + SER_HEADER, len, &inner));
    if (s > Warning) return s;
    GState *w = new_state(g->t.guid, saved, inner);
    if (!w) return Error;
    *state = w;
    return s;
}
