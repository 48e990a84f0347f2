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
 *  - the Python runtime (guard_core.h, shared with the FMI 3.0 guard): in a host without
 *    libpython (a C/C++ program) the guard loads one itself, RTLD_GLOBAL, and gives the interpreter that library's home; each
 *    host thread gets one Python thread state, kept (pythonfmu would make and free one per
 *    call); the last fmi2FreeInstance takes this FMU's resources folder off sys.path and its
 *    modules out of sys.modules; pythonfmu's interpreter state is finalized before pythonfmu's
 *    own exit-time destructors run (at exit or when this library is unloaded), so no host needs
 *    to call finalizePythonInterpreter() (still exported and forwarded, for hosts that do).
 */
#define _GNU_SOURCE
/* what this guard shares with the FMI 3.0 one (fmi3_guard.c): the Python runtime, the rules
 * table, the state registry and the serialization header */
#include "guard_core.h"

/* The FMI 2.0.1 types and function prototypes from the standard's own headers (fmi2/, 2-clause
 * BSD, Modelica Association; the copies fmpy ships): the functions defined below must match
 * their prototypes there, and the inner library's functions are reached through the
 * standard's function types. */
#include "fmi2Functions.h"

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
} Inner;


static Inner F;

static int load_inner(void) {
    if (inner_handle) return 1;
    char path[4096];
    void *h = open_inner(path, sizeof path);
    if (!h) return 0;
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
#undef SYM
    *(void **)(&inner_finalize) = dlsym(h, "finalizePythonInterpreter");
    inner_handle = h;
    return 1;
}

/* -- an instance ------------------------------------------------------------------------------ */
typedef struct Guard {
    fmi2Component inner;
    int state;
    int worst;                          /* worst status logged by the model during this call */
    int live;
    fmi2CallbackFunctions host, mine;
    char name[256];
    char reason[512];                   /* why the instance is in error or fatal */
    double last_time;
    unsigned generation;                /* of the Python interpreter it was made in */
    RuleTable t;                        /* GUID, resources folder, variables, rules */
} Guard;


/* The message goes out as the format string with every '%' doubled and no arguments: a host
 * that formats it (as the standard says) and one that prints it as it is both show the text. */
static void forward(Guard *g, fmi2String name, fmi2Status status, fmi2String category, const char *msg) {
    if (!logger_usable((const void *)g->host.logger)) return;   /* none, or Python's and Python gone */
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

/* A call after the host ended Python (python_gone): answered here, never forwarded. fmi2Terminate
 * is a warning (there is nothing left to terminate), every other call an error. */
static fmi2Status orphaned(Guard *g, const char *fn, const char *why) {
    fmi2Status s = strcmp(fn, "fmi2Terminate") == 0 ? fmi2Warning : fmi2Error;
    glog(g, s, "%s: not forwarded to the model: %s", fn, why);
    return s;
}

/* every FMI function's start: a live instance of this library, the interpreter still there, this
 * thread's Python thread state, this build's modules in sys.modules */
#define GUARD(c) Guard *g = (Guard *)(c); if (!g || g->live != 0x5eed) return fmi2Error; g->worst = fmi2OK; \
    const char *gone_ = python_gone(g->generation); if (gone_) return orphaned(g, __func__, gone_); \
    adopt_thread(); claim_modules(g->t.resdir, g->t.guid, g->t.slave)

static const char *type_name(char type) {
    return type == 'R' ? "Real" : type == 'I' ? "Integer" : type == 'E' ? "Enumeration"
         : type == 'B' ? "Boolean" : "String";
}

static int check_vars(Guard *g, const char *fn, const fmi2ValueReference vr[], size_t n, char type, int setting) {
    char msg[1024];
    if (check_vars_msg(&g->t, msg, sizeof msg, fn, vr, n, type, 'I', type_name, setting, g->state == S_STEP,
                       state_name(g->state))) return 1;
    glog(g, fmi2Error, "%s", msg);
    return 0;
}

static int check_range(Guard *g, const char *fn, const fmi2ValueReference vr[], size_t n, const double *rv,
                       const int *iv) {
    char msg[1024];
    if (check_range_msg(&g->t, msg, sizeof msg, fn, vr, n, rv ? (const void *)rv : (const void *)iv,
                        rv ? 'd' : 'i')) return 1;
    glog(g, fmi2Error, "%s", msg);
    return 0;
}

/* -- FMU states: the serialized header's magic (the FMI 3.0 guard has its own) ------------------ */
#define SER_MAGIC "CSTRFMU1"

/* -- the FMI functions -------------------------------------------------------------------- */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                                     const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                     fmi2Boolean loggingOn) {
    Guard *g = calloc(1, sizeof(Guard));
    if (!g) {
        if (functions && logger_usable((const void *)functions->logger))
            functions->logger(functions->componentEnvironment, name ? name : "instance", fmi2Error, "logStatusError",
                              "fmi2Instantiate: out of memory");
        return NULL;
    }
    g->live = 0x5eed;
    if (functions) g->host = *functions;
    snprintf(g->name, sizeof g->name, "%s", name ? name : "instance");
    if (type != fmi2CoSimulation) {
        glog(g, fmi2Error, "fmi2Instantiate: only co-simulation (fmi2CoSimulation) is supported");
        goto fail;
    }
    char why[8192];
    if (!read_rules(&g->t, resources, 1, why, sizeof why)) {
        glog(g, fmi2Error, "fmi2Instantiate: %s", why);
        goto fail;
    }
    if (!guid || strcmp(guid, g->t.guid) != 0) {
        glog(g, fmi2Error, "fmi2Instantiate: GUID %s does not match this FMU's %s", guid ? guid : "(null)", g->t.guid);
        goto fail;
    }
    char err[2048], warn[2048];
    int ready = runtime_before_instantiate(&g->t, load_inner, err, sizeof err, warn, sizeof warn);
    if (warn[0]) glog(g, fmi2Warning, "fmi2Instantiate: %s", warn);       /* said even if what follows fails */
    if (!ready) {
        glog(g, fmi2Error, "fmi2Instantiate: %s", err);
        goto fail;
    }
    char uri[4096 * 3 + 16];
    inner_uri(g->t.resdir, uri, sizeof uri);
    g->mine = g->host;
    g->mine.logger = guard_logger;
    g->mine.componentEnvironment = g;
    int held = py_holds_gil();
    g->inner = F.Instantiate(name, type, guid, uri, &g->mine, visible, loggingOn);
    if (!g->inner) {
        py_release_kept_gil(held);
        glog(g, fmi2Error, "fmi2Instantiate: pythonfmu could not instantiate the model%s%s",
             g->reason[0] ? ": " : " (it said nothing)", g->reason);
        goto fail;
    }
    runtime_instantiated(&g->t);
    g->generation = py_generation;
    g->state = S_INSTANTIATED;
    return g;
fail:
    free_rules(&g->t);
    g->live = 0;
    free(g);
    return NULL;
}

EXPORT void fmi2FreeInstance(fmi2Component c) {
    Guard *g = (Guard *)c;
    if (!g || g->live != 0x5eed) return;
    const char *gone = python_gone(g->generation);
    if (gone) {
        glog(g, fmi2Warning, "fmi2FreeInstance: %s; the model's Python objects are left to the end of the process",
             gone);
    } else {
        adopt_thread();
        claim_modules(g->t.resdir, g->t.guid, g->t.slave);
        if (g->state != S_FATAL && g->inner) F.FreeInstance(g->inner);     /* after fatal: leak, never touch */
    }
    if (g->inner) runtime_freed(&g->t);
    g->live = 0;
    free_rules(&g->t);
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
                glog(g, fmi2Error, "fmi2GetReal: %s is NaN%s%s", find_var(&g->t, vr[i])->name,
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
    if (existing && strcmp(existing->guid, g->t.guid) == 0) {       /* overwrite the given state */
        fmi2FMUstate old = existing->inner;
        F.FreeFMUstate(g->inner, &old);
        existing->inner = inner;
        existing->saved_state = g->state;
        return s;
    }
    GState *w = new_state(g->t.guid, g->state, inner);
    if (!w) { F.FreeFMUstate(g->inner, &inner); glog(g, fmi2Error, "fmi2GetFMUstate: out of memory"); return fmi2Error; }
    *state = w;
    return s;
}

static GState *checked_state(Guard *g, const char *fn, fmi2FMUstate state) {
    char msg[1024];
    GState *w = checked_state_msg(msg, sizeof msg, fn, state, g->t.guid);
    if (!w) glog(g, fmi2Error, "%s", msg);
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
    delete_state(w);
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
    ser_write_header((unsigned char *)bytes, SER_MAGIC, g->t.guid, n, w->saved_state);
    return s;
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi2DeSerializeFMUstate")) return fmi2Error;
    if (!state || (!bytes && size)) { glog(g, fmi2Error, "fmi2DeSerializeFMUstate: NULL pointer"); return fmi2Error; }
    char msg[1024];
    size_t len;
    int saved;
    if (!ser_check_msg(msg, sizeof msg, "fmi2DeSerializeFMUstate", (const unsigned char *)bytes, size, SER_MAGIC,
                       g->t.guid, M_ALL, &len, &saved)) {
        glog(g, fmi2Error, "%s", msg);
        return fmi2Error;
    }
    fmi2FMUstate inner = NULL;
    fmi2Status s = settle(g, F.DeSerializeFMUstate(g->inner, bytes + SER_HEADER, len, &inner));
    if (s > fmi2Warning) return s;
    GState *w = new_state(g->t.guid, saved, inner);
    if (!w) return fmi2Error;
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

