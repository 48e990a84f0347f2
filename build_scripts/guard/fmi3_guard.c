/* fmi3_guard: the FMI 3.0 co-simulation rules, enforced in front of pythonfmu3's binary.
 *
 * The FMI 3.0 FMUs of this project ship this library as binaries/x86_64-linux/<id>.so and
 * pythonfmu3's own binary (libpythonfmu-export.so) beside it as <id>.pythonfmu.so. It is the
 * FMI 2.0 guard (fmi_guard.c) for the other version of the standard: each call is checked here
 * first, against the FMI 3.0 co-simulation state machine (below) and against the variables'
 * types, ranges and when each may be set (resources/fmi_guard.txt, the same table as for
 * FMI 2.0, with FMI 3.0 type letters F I L U B S E and the instantiationToken as its guid).
 * A call that breaks a rule returns fmi3Error with a logged message naming the function, the
 * state or the value reference, and changes nothing. Then the call goes to pythonfmu3 0.3.4:
 *
 *  - pythonfmu3 turns every Python exception into fmi3Fatal, so the models log configuration
 *    errors (status fmi3Error) and return normally; a call during which an error was logged
 *    returns fmi3Error here (fmi3DoStep: fmi3Discard);
 *  - the functions pythonfmu3 does not implement throw a C++ exception outside any try and
 *    abort the host (std::terminate): Float32, Int8/16, UInt8/16/32, Binary and Clock access,
 *    variable dependencies, intervals and shifts, fmi3EvaluateDiscreteStates,
 *    fmi3ActivateModelPartition, fmi3InstantiateScheduledExecution. Those and every other
 *    function these FMUs do not support (Model Exchange, Event Mode, Configuration Mode,
 *    derivatives) are answered here, fmi3Error and a message naming the function; never
 *    forwarded. fmi3InstantiateModelExchange/ScheduledExecution return NULL with a reason;
 *  - pythonfmu3's fmi3EnterEventMode/EnterStepMode/EnterConfigurationMode/... only flip a state
 *    variable of its own that nothing reads: the state machine is this library's;
 *  - fmi3DoStep: pythonfmu3 never sets *eventHandlingNeeded and *earlyReturn and sets
 *    *terminateSimulation only sometimes; every out-argument is set here;
 *  - fmi3EnterInitializationMode: pythonfmu3 ignores tolerance, start and stop time and never
 *    calls the model's setup_experiment; they are checked here and handed to the model through
 *    a reserved value reference (EXPERIMENT_VR below);
 *  - pythonfmu3 reads nValues items of the Python list without checking: nValues must equal
 *    nValueReferences (these FMUs have no arrays);
 *  - a Float64 read as NaN is fmi3Error (never NaN with fmi3OK);
 *  - FMU states are wrapped and serialized states carry a checked header (guard_core.h);
 *  - after fmi3Fatal no call reaches pythonfmu3 again: every later call is fmi3Error,
 *    fmi3FreeInstance frees only this side;
 *  - the Python runtime is guard_core.h's: a libpython loaded in hosts without one, one thread
 *    state per host thread, sys.path/sys.modules cleaned after the last fmi3FreeInstance, and
 *    pythonfmu3's interpreter state (PyState, whose own thread ends the interpreter it started)
 *    dropped before pythonfmu3's exit-time destructors run.
 *
 * The state machine (FMI 3.0.2, section 4.2 "State Machine for Co-Simulation" with 4.2.1 "State:
 * Step Mode", and the common states of section 2.3 "State Machine and Semantics"), for an FMU
 * without Event Mode (eventModeUsed must be false), structural parameters, clocks or intermediate
 * update:
 *   Instantiated        -- fmi3EnterInitializationMode --> Initialization Mode (2.3.2)
 *   Initialization Mode -- fmi3ExitInitializationMode  --> Step Mode (2.3.3: eventModeUsed = false)
 *   Step Mode           -- fmi3DoStep (OK, Warning, and Discard: "the FMU is in the same state
 *                          as before the call", 2.2.4) --> Step Mode
 *   Step Mode           -- fmi3Terminate (super state Initialized, 2.3.4) --> Terminated
 *   any but fatal       -- fmi3Reset --> Instantiated (2.3.1)
 *   any (super state FMU State Settable, 2.3.1) -- a function returning fmi3Error --> Terminated
 *                          (here "Terminated (after fmi3Error)", to tell why); fmi3Fatal -->
 *                          nothing but fmi3FreeInstance (2.2.4).
 *   Allowed besides: fmi3SetDebugLogging, fmi3Reset, fmi3GetFMUState/SetFMUState/FreeFMUState/
 *   SerializedFMUStateSize/SerializeFMUState/DeserializeFMUState in every state (2.3.1);
 *   fmi3Get{VariableType} in Instantiated (start values, 2.3.2), Initialization Mode, Step Mode
 *   and Terminated (2.3.8); fmi3Set{VariableType} in Instantiated, Initialization Mode and Step
 *   Mode, for the variables the rules table allows in each (the build's set_rule: before step
 *   mode / in step mode).
 *   Never allowed here: fmi3EnterConfigurationMode ("must not be called if the FMU contains no
 *   structural parameter", 2.3.6), fmi3ExitConfigurationMode (only in Configuration and
 *   Reconfiguration Mode), fmi3EnterEventMode (eventModeUsed = false), fmi3EnterStepMode,
 *   fmi3UpdateDiscreteStates, fmi3EvaluateDiscreteStates (Event Mode, 2.3.5), the Model Exchange
 *   functions ("can only be called in Model Exchange") and the clock functions.
 *   A call the guard refuses changes no state (as in the FMI 2.0 guard; the standard would allow
 *   Terminated, this is more lenient, not stricter).
 *   Not enforced: "fmi3Get{VariableType} is not allowed after fmi3Set{VariableType} without
 *   fmi3DoStep in between" (4.2.1), nor that the first fmi3DoStep starts at startTime or that no
 *   step goes past stopTime (2.3.2): the model gets start and stop time through the channel below.
 */
#define _GNU_SOURCE
/* what this guard shares with the FMI 2.0 one (fmi_guard.c): the Python runtime, the rules
 * table, the state registry and the serialization header */
#include "guard_core.h"

/* The FMI 3.0 types and function prototypes from the standard's own headers (fmi3/, 2-clause
 * BSD, Modelica Association; the copies fmpy 0.3.32 ships): every function of fmi3Functions.h
 * is defined below and must match its prototype there; the inner library's functions are
 * reached through the standard's function types. */
#include "fmi3Functions.h"

/* The experiment channel: the one value reference a guard sends that no host may. pythonfmu3
 * never hands the arguments of fmi3EnterInitializationMode to the model (and never calls its
 * setup_experiment), so before forwarding that call the guard calls the inner
 *     fmi3SetFloat64(inner, {EXPERIMENT_VR}, 1, {startTime, stopTime or NaN, tolerance or NaN}, 3)
 * and the models' set_float64 recognises it. INT32_MAX: pythonfmu3 passes value references to
 * Python as a C int (Py_BuildValue("i")), so a larger one would arrive negative; the build never
 * numbers a variable so high, so the rules table never lists it and a host using it is refused
 * as an unknown value reference by the normal checks. */
#define EXPERIMENT_VR 2147483647u

/* -- states (FMI 3.0 co-simulation, see above) and the functions allowed in each ------------ */
enum { S_INSTANTIATED = 1, S_INIT = 2, S_STEP = 4, S_TERMINATED = 8, S_ERROR = 16, S_FATAL = 32 };
#define M_ALL (S_INSTANTIATED | S_INIT | S_STEP | S_TERMINATED | S_ERROR)   /* FMU State Settable */
#define M_GET (S_INSTANTIATED | S_INIT | S_STEP | S_TERMINATED | S_ERROR)
#define M_SET (S_INSTANTIATED | S_INIT | S_STEP)

static const char *state_name(int s) {
    switch (s) {
    case S_INSTANTIATED: return "Instantiated";
    case S_INIT: return "Initialization Mode";
    case S_STEP: return "Step Mode";
    case S_TERMINATED: return "Terminated";
    case S_ERROR: return "Terminated (after fmi3Error)";
    case S_FATAL: return "fatal";
    }
    return "unknown";
}

/* -- the inner library (pythonfmu3) ------------------------------------------------------- */
typedef struct {
    fmi3InstantiateCoSimulationTYPE *InstantiateCoSimulation;
    fmi3FreeInstanceTYPE *FreeInstance;
    fmi3SetDebugLoggingTYPE *SetDebugLogging;
    fmi3EnterInitializationModeTYPE *EnterInitializationMode;
    fmi3ExitInitializationModeTYPE *ExitInitializationMode;
    fmi3TerminateTYPE *Terminate;
    fmi3ResetTYPE *Reset;
    fmi3GetFloat64TYPE *GetFloat64;
    fmi3GetInt32TYPE *GetInt32;
    fmi3GetInt64TYPE *GetInt64;
    fmi3GetUInt64TYPE *GetUInt64;
    fmi3GetBooleanTYPE *GetBoolean;
    fmi3GetStringTYPE *GetString;
    fmi3SetFloat64TYPE *SetFloat64;
    fmi3SetInt32TYPE *SetInt32;
    fmi3SetInt64TYPE *SetInt64;
    fmi3SetUInt64TYPE *SetUInt64;
    fmi3SetBooleanTYPE *SetBoolean;
    fmi3SetStringTYPE *SetString;
    fmi3GetFMUStateTYPE *GetFMUState;
    fmi3SetFMUStateTYPE *SetFMUState;
    fmi3FreeFMUStateTYPE *FreeFMUState;
    fmi3SerializedFMUStateSizeTYPE *SerializedFMUStateSize;
    fmi3SerializeFMUStateTYPE *SerializeFMUState;
    fmi3DeserializeFMUStateTYPE *DeserializeFMUState;
    fmi3DoStepTYPE *DoStep;
} Inner;

static Inner F;

static int load_inner(void) {
    if (inner_handle) return 1;
    char path[4096];
    void *h = open_inner(path, sizeof path);
    if (!h) return 0;
#define SYM(field, name) do { *(void **)(&F.field) = dlsym(h, name); if (!F.field) { \
        snprintf(inner_problem, sizeof inner_problem, "%s lacks %s", path, name); dlclose(h); return 0; } } while (0)
    SYM(InstantiateCoSimulation, "fmi3InstantiateCoSimulation"); SYM(FreeInstance, "fmi3FreeInstance");
    SYM(SetDebugLogging, "fmi3SetDebugLogging");
    SYM(EnterInitializationMode, "fmi3EnterInitializationMode");
    SYM(ExitInitializationMode, "fmi3ExitInitializationMode");
    SYM(Terminate, "fmi3Terminate"); SYM(Reset, "fmi3Reset");
    SYM(GetFloat64, "fmi3GetFloat64"); SYM(GetInt32, "fmi3GetInt32"); SYM(GetInt64, "fmi3GetInt64");
    SYM(GetUInt64, "fmi3GetUInt64"); SYM(GetBoolean, "fmi3GetBoolean"); SYM(GetString, "fmi3GetString");
    SYM(SetFloat64, "fmi3SetFloat64"); SYM(SetInt32, "fmi3SetInt32"); SYM(SetInt64, "fmi3SetInt64");
    SYM(SetUInt64, "fmi3SetUInt64"); SYM(SetBoolean, "fmi3SetBoolean"); SYM(SetString, "fmi3SetString");
    SYM(GetFMUState, "fmi3GetFMUState"); SYM(SetFMUState, "fmi3SetFMUState");
    SYM(FreeFMUState, "fmi3FreeFMUState"); SYM(SerializedFMUStateSize, "fmi3SerializedFMUStateSize");
    SYM(SerializeFMUState, "fmi3SerializeFMUState"); SYM(DeserializeFMUState, "fmi3DeserializeFMUState");
    SYM(DoStep, "fmi3DoStep");
#undef SYM
    *(void **)(&inner_finalize) = dlsym(h, "finalizePythonInterpreter");
    inner_handle = h;
    return 1;
}

/* -- an instance ------------------------------------------------------------------------------ */
#define LIVE 0x5eed3

typedef struct Guard {
    fmi3Instance inner;
    int state;
    int worst;                          /* worst status logged by the model during this call */
    int live;
    fmi3InstanceEnvironment env;        /* the host's */
    fmi3LogMessageCallback host_log;    /* the host's, may be NULL */
    int log_all;                        /* every category on (loggingOn, fmi3SetDebugLogging(.., 0, ..)) */
    char **cats;                        /* else only these (fmi3SetDebugLogging with categories) */
    size_t ncats;
    char name[256];
    char reason[512];                   /* why the instance is in error or fatal */
    unsigned generation;                /* of the Python interpreter it was made in */
    RuleTable t;                        /* instantiationToken, resources folder, variables, rules */
} Guard;

/* -- messages ------------------------------------------------------------------------------- */
/* pythonfmu3 filters nothing but by the categories given to it, and a model's error logged under
 * a category the host did not turn on would never reach the guard: pythonfmu3 always gets every
 * category (nCategories = 0) and the guard applies the host's choice on the way out (the
 * standard, 2.3.1 fmi3SetDebugLogging: only categories turned on; errors "regardless of the
 * current logging settings", 2.2.3). The FMI 3.0 callback is not printf-style: messages go
 * out as they are. */
static int category_on(const Guard *g, const char *category) {
    if (!g->ncats) return g->log_all;
    for (size_t i = 0; i < g->ncats; i++)
        if (strcmp(g->cats[i], category) == 0) return 1;
    return 0;
}

static void forward(Guard *g, fmi3Status status, const char *category, const char *msg) {
    if (!logger_usable((const void *)g->host_log)) return;   /* none, or Python's and Python gone */
    if (status < fmi3Error && !category_on(g, category)) return;
    g->host_log(g->env, status, category, msg);
}

static void glog(Guard *g, fmi3Status status, const char *fmt, ...) {
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (status >= fmi3Error) snprintf(g->reason, sizeof g->reason, "%s", msg);
    forward(g, status, status >= fmi3Error ? "logStatusError" : status == fmi3Warning ? "logStatusWarning" : "logAll",
            msg);
}

static void guard_logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    Guard *g = (Guard *)env;
    if (!g) return;
    if ((int)status > g->worst) g->worst = status;
    if (status >= fmi3Error && message) snprintf(g->reason, sizeof g->reason, "%s", message);
    forward(g, status, category ? category : "", message ? message : "");
}

static void clear_categories(Guard *g) {
    for (size_t i = 0; i < g->ncats; i++) free(g->cats[i]);
    free(g->cats);
    g->cats = NULL;
    g->ncats = 0;
}

/* -- common checks ------------------------------------------------------------------------ */
/* A refusal after fmi3Error or fmi3Fatal names the error that led there, and keeps it as the
 * reason (later refusals do not nest their own messages into it). */
static int allowed(Guard *g, int mask, const char *fn) {
    char kept[sizeof g->reason];
    if (g->state == S_FATAL) {
        memcpy(kept, g->reason, sizeof kept);
        glog(g, fmi3Error, "%s: not allowed after fmi3Fatal (%s); only fmi3FreeInstance", fn, kept);
        memcpy(g->reason, kept, sizeof kept);
        return 0;
    }
    if (!(g->state & mask)) {
        memcpy(kept, g->reason, sizeof kept);
        glog(g, fmi3Error, "%s is not allowed in state %s%s%s", fn, state_name(g->state),
             g->state == S_ERROR && kept[0] ? "; the error was: " : "", g->state == S_ERROR ? kept : "");
        if (g->state == S_ERROR) memcpy(g->reason, kept, sizeof kept);
        return 0;
    }
    return 1;
}

/* a function of the state machine that is allowed in no state these FMUs reach */
static fmi3Status never_allowed(Guard *g, const char *fn, const char *why) {
    if (!allowed(g, M_ALL, fn)) return fmi3Error;        /* after fatal: that message */
    glog(g, fmi3Error, "%s is not allowed in state %s (%s)", fn, state_name(g->state), why);
    return fmi3Error;
}

/* a function these FMUs do not support: answered here, never forwarded (pythonfmu3 would throw
 * outside any try for most, aborting the host) */
static fmi3Status unsupported(Guard *g, const char *fn, const char *why) {
    glog(g, fmi3Error, "%s is not supported (%s)", fn, why);
    return fmi3Error;
}

/* the status of a call that reached the model: an error it logged makes OK an error;
 * an error moves the instance to Terminated (after fmi3Error), a fatal status to fatal */
static fmi3Status settle(Guard *g, fmi3Status s) {
    if (s == fmi3OK && g->worst >= fmi3Error) s = fmi3Error;
    if (s == fmi3Fatal) g->state = S_FATAL;
    else if (s == fmi3Error) g->state = S_ERROR;
    return s;
}

/* a get: an error logged during it is fmi3Error, but leaves the state as it was */
static fmi3Status got(Guard *g, fmi3Status s) {
    return s == fmi3OK && g->worst >= fmi3Error ? fmi3Error : (s == fmi3Fatal ? settle(g, s) : s);
}

/* A call after the host ended Python (python_gone): answered here, never forwarded. fmi3Terminate
 * is a warning (there is nothing left to terminate), every other call an error. */
static fmi3Status orphaned(Guard *g, const char *fn, const char *why) {
    fmi3Status s = strcmp(fn, "fmi3Terminate") == 0 ? fmi3Warning : fmi3Error;
    glog(g, s, "%s: not forwarded to the model: %s", fn, why);
    return s;
}

/* every FMI function's start: a live instance of this library, the interpreter still there, this
 * thread's Python thread state, this build's modules in sys.modules */
#define GUARD(c) Guard *g = (Guard *)(c); if (!g || g->live != LIVE) return fmi3Error; g->worst = fmi3OK; \
    const char *gone_ = python_gone(g->generation); if (gone_) return orphaned(g, __func__, gone_); \
    adopt_thread(); claim_modules(g->t.resdir, g->t.guid, g->t.slave)

static const char *type_name(char type) {
    switch (type) {
    case 'F': return "Float64";
    case 'I': return "Int32";
    case 'L': return "Int64";
    case 'U': return "UInt64";
    case 'B': return "Boolean";
    case 'S': return "String";
    case 'E': return "Enumeration";
    }
    return "unknown";
}

/* value references known, of this type, settable now (setting), one value each */
static int check_vars(Guard *g, const char *fn, const fmi3ValueReference vr[], size_t n, size_t nValues, char type,
                      int setting) {
    if (nValues != n) {
        glog(g, fmi3Error, "%s: nValues = %zu for %zu value references (these FMUs have no array variables)", fn,
             nValues, n);
        return 0;
    }
    char msg[1024];
    /* Enumerations go through fmi3GetInt64/fmi3SetInt64 in FMI 3.0 */
    if (check_vars_msg(&g->t, msg, sizeof msg, fn, vr, n, type, 'L', type_name, setting, g->state == S_STEP,
                       state_name(g->state))) return 1;
    glog(g, fmi3Error, "%s", msg);
    return 0;
}

static int check_range(Guard *g, const char *fn, const fmi3ValueReference vr[], size_t n, const void *values,
                       char kind) {
    char msg[1024];
    if (check_range_msg(&g->t, msg, sizeof msg, fn, vr, n, values, kind)) return 1;
    glog(g, fmi3Error, "%s", msg);
    return 0;
}

/* -- FMU states: the serialized header's magic (the FMI 2.0 guard's is CSTRFMU1) ------------- */
#define SER_MAGIC "CSTRFMU3"

static GState *checked_state(Guard *g, const char *fn, fmi3FMUState state) {
    char msg[1024];
    GState *w = checked_state_msg(msg, sizeof msg, fn, state, g->t.guid);
    if (!w) glog(g, fmi3Error, "%s", msg);
    return w;
}

/* ================================ the FMI 3.0 functions ================================== */

/* -- inquire version, instantiation, logging ------------------------------------------------ */
EXPORT const char *fmi3GetVersion(void) { return fmi3Version; }

/* before an instance exists: said through the callback the host gave, if any */
static void say(fmi3InstanceEnvironment env, fmi3LogMessageCallback log, const char *msg) {
    if (logger_usable((const void *)log)) log(env, fmi3Error, "logStatusError", msg);
}

EXPORT fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                                 fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                                 fmi3InstanceEnvironment instanceEnvironment,
                                                 fmi3LogMessageCallback logMessage) {
    say(instanceEnvironment, logMessage, "fmi3InstantiateModelExchange: this FMU is for co-simulation only "
        "(no <ModelExchange> in its modelDescription.xml); use fmi3InstantiateCoSimulation");
    return NULL;
}

EXPORT fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                                      fmi3String resourcePath, fmi3Boolean visible,
                                                      fmi3Boolean loggingOn,
                                                      fmi3InstanceEnvironment instanceEnvironment,
                                                      fmi3LogMessageCallback logMessage,
                                                      fmi3ClockUpdateCallback clockUpdate,
                                                      fmi3LockPreemptionCallback lockPreemption,
                                                      fmi3UnlockPreemptionCallback unlockPreemption) {
    say(instanceEnvironment, logMessage, "fmi3InstantiateScheduledExecution: this FMU is for co-simulation only "
        "(no <ScheduledExecution> in its modelDescription.xml); use fmi3InstantiateCoSimulation");
    return NULL;
}

EXPORT fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                                fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                                fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                                const fmi3ValueReference requiredIntermediateVariables[],
                                                size_t nRequiredIntermediateVariables,
                                                fmi3InstanceEnvironment instanceEnvironment,
                                                fmi3LogMessageCallback logMessage,
                                                fmi3IntermediateUpdateCallback intermediateUpdate) {
    Guard *g = calloc(1, sizeof(Guard));
    if (!g) { say(instanceEnvironment, logMessage, "fmi3InstantiateCoSimulation: out of memory"); return NULL; }
    g->live = LIVE;
    g->env = instanceEnvironment;
    g->host_log = logMessage;
    g->log_all = loggingOn ? 1 : 0;
    snprintf(g->name, sizeof g->name, "%s", instanceName ? instanceName : "instance");
    /* "must be a non empty string (... at least one character that is not a white space)",
     * 2.3.1; pythonfmu3 would make a std::string of a NULL */
    size_t blank = instanceName ? strspn(instanceName, " \t\r\n\v\f") : 0;
    if (!instanceName || !instanceName[blank]) {
        glog(g, fmi3Error, "fmi3InstantiateCoSimulation: the instanceName must be a non-empty string");
        goto fail;
    }
    if (eventModeUsed) {
        glog(g, fmi3Error, "fmi3InstantiateCoSimulation: eventModeUsed = true, but this FMU has no Event Mode "
             "(hasEventMode = false)");
        goto fail;
    }
    if (nRequiredIntermediateVariables) {
        glog(g, fmi3Error, "fmi3InstantiateCoSimulation: %zu required intermediate variables, but this FMU has none "
             "(no variable with intermediateUpdate = true)", nRequiredIntermediateVariables);
        goto fail;
    }
    /* earlyReturnAllowed: harmless, these FMUs never return early (earlyReturn is always false) */
    char why[8192];
    if (!read_rules(&g->t, resourcePath, 0, why, sizeof why)) {
        glog(g, fmi3Error, "fmi3InstantiateCoSimulation: %s", why);
        goto fail;
    }
    if (!instantiationToken || strcmp(instantiationToken, g->t.guid) != 0) {
        glog(g, fmi3Error, "fmi3InstantiateCoSimulation: instantiationToken %s does not match this FMU's %s",
             instantiationToken ? instantiationToken : "(null)", g->t.guid);
        goto fail;
    }
    char err[2048], warn[2048];
    int ready = runtime_before_instantiate(&g->t, load_inner, err, sizeof err, warn, sizeof warn);
    if (warn[0]) glog(g, fmi3Warning, "fmi3InstantiateCoSimulation: %s", warn);       /* said even if what follows fails */
    if (!ready) {
        glog(g, fmi3Error, "fmi3InstantiateCoSimulation: %s", err);
        goto fail;
    }
    char uri[4096 * 3 + 16];
    inner_uri(g->t.resdir, uri, sizeof uri);
    /* pythonfmu3 makes its interpreter state (PyState) before the model, so even an instantiation
     * that fails leaves one to drop before its exit-time destructors */
    inner_state_live = 1;
    int held = py_holds_gil();
    g->inner = F.InstantiateCoSimulation(instanceName, instantiationToken, uri, visible, loggingOn, fmi3False,
                                         fmi3False, NULL, 0, g, guard_logger, NULL);
    if (!g->inner) {
        py_release_kept_gil(held);
        glog(g, fmi3Error, "fmi3InstantiateCoSimulation: pythonfmu3 could not instantiate the model%s%s",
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

EXPORT void fmi3FreeInstance(fmi3Instance c) {
    Guard *g = (Guard *)c;
    if (!g || g->live != LIVE) return;
    const char *gone = python_gone(g->generation);
    if (gone) {
        glog(g, fmi3Warning, "fmi3FreeInstance: %s; the model's Python objects are left to the end of the process",
             gone);
    } else {
        adopt_thread();
        claim_modules(g->t.resdir, g->t.guid, g->t.slave);
        if (g->state != S_FATAL && g->inner) F.FreeInstance(g->inner);     /* after fatal: leak, never touch */
    }
    if (g->inner) runtime_freed(&g->t);
    g->live = 0;
    clear_categories(g);
    free_rules(&g->t);
    free(g);
}

EXPORT fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean loggingOn, size_t nCategories,
                                      const fmi3String categories[]) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi3SetDebugLogging")) return fmi3Error;
    if (nCategories && !categories) {
        glog(g, fmi3Error, "fmi3SetDebugLogging: NULL categories for nCategories = %zu", nCategories);
        return fmi3Error;
    }
    for (size_t i = 0; i < nCategories; i++)
        if (!categories[i]) { glog(g, fmi3Error, "fmi3SetDebugLogging: category %zu is NULL", i); return fmi3Error; }
    if (!nCategories) {
        clear_categories(g);
        g->log_all = loggingOn ? 1 : 0;
    } else if (loggingOn) {                     /* these on: from now on only the ones listed */
        for (size_t i = 0; i < nCategories; i++) {
            if (g->ncats && category_on(g, categories[i])) continue;
            char **more = realloc(g->cats, (g->ncats + 1) * sizeof *more);
            char *copy = strdup(categories[i]);
            if (!more || !copy) { free(copy); if (more) g->cats = more; glog(g, fmi3Error, "fmi3SetDebugLogging: out of memory"); return fmi3Error; }
            g->cats = more;
            g->cats[g->ncats++] = copy;
        }
    } else {                                    /* these off */
        for (size_t i = 0; i < nCategories; i++)
            for (size_t k = 0; k < g->ncats; k++)
                if (strcmp(g->cats[k], categories[i]) == 0) {
                    free(g->cats[k]);
                    g->cats[k] = g->cats[--g->ncats];
                    break;
                }
        if (!g->ncats) g->log_all = 0;
    }
    /* pythonfmu3: debug messages on when any category is, every category (see forward) */
    return settle(g, F.SetDebugLogging(g->inner, g->log_all || g->ncats ? fmi3True : fmi3False, 0, NULL));
}

/* -- initialization, termination, reset ---------------------------------------------------- */
EXPORT fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                              fmi3Float64 startTime, fmi3Boolean stopTimeDefined,
                                              fmi3Float64 stopTime) {
    GUARD(c);
    if (!allowed(g, S_INSTANTIATED, "fmi3EnterInitializationMode")) return fmi3Error;
    if (!isfinite(startTime) || (stopTimeDefined && !(stopTime >= startTime))
        || (toleranceDefined && !(tolerance > 0 && tolerance < 1))) {
        glog(g, fmi3Error, "fmi3EnterInitializationMode: start %g, stop %g%s, tolerance %g%s: need a finite start, "
             "stop >= start, 0 < tolerance < 1", startTime, stopTime, stopTimeDefined ? "" : " (undefined)",
             tolerance, toleranceDefined ? "" : " (undefined)");
        return fmi3Error;
    }
    const fmi3ValueReference vr[1] = {EXPERIMENT_VR};
    const fmi3Float64 experiment[3] = {startTime, stopTimeDefined ? stopTime : NAN, toleranceDefined ? tolerance : NAN};
    fmi3Status s = settle(g, F.SetFloat64(g->inner, vr, 1, experiment, 3));
    if (s > fmi3Warning) return s;
    fmi3Status s2 = settle(g, F.EnterInitializationMode(g->inner, toleranceDefined, tolerance, startTime,
                                                         stopTimeDefined, stopTime));
    if (s2 <= fmi3Warning) g->state = S_INIT;
    return s2 > s ? s2 : s;
}

EXPORT fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    GUARD(c);
    if (!allowed(g, S_INIT, "fmi3ExitInitializationMode")) return fmi3Error;
    fmi3Status s = settle(g, F.ExitInitializationMode(g->inner));
    if (s <= fmi3Warning) g->state = S_STEP;
    return s;
}

EXPORT fmi3Status fmi3Terminate(fmi3Instance c) {
    GUARD(c);
    if (!allowed(g, S_STEP, "fmi3Terminate")) return fmi3Error;
    fmi3Status s = settle(g, F.Terminate(g->inner));
    if (s <= fmi3Warning) g->state = S_TERMINATED;
    return s;
}

EXPORT fmi3Status fmi3Reset(fmi3Instance c) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi3Reset")) return fmi3Error;
    fmi3Status s = settle(g, F.Reset(g->inner));
    if (s <= fmi3Warning) { g->state = S_INSTANTIATED; g->reason[0] = 0; }
    return s;
}

/* -- the modes these FMUs never enter ---------------------------------------------------------- */
EXPORT fmi3Status fmi3EnterEventMode(fmi3Instance c) {
    GUARD(c);
    return never_allowed(g, "fmi3EnterEventMode", "eventModeUsed = false: this FMU has no Event Mode");
}
EXPORT fmi3Status fmi3EnterStepMode(fmi3Instance c) {
    GUARD(c);
    return never_allowed(g, "fmi3EnterStepMode", "only in Event Mode, which this FMU never enters");
}
EXPORT fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) {
    GUARD(c);
    return never_allowed(g, "fmi3EnterConfigurationMode", "this FMU has no structural parameters");
}
EXPORT fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) {
    GUARD(c);
    return never_allowed(g, "fmi3ExitConfigurationMode",
                         "only in Configuration Mode or Reconfiguration Mode, which this FMU never enters");
}
EXPORT fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) {
    GUARD(c);
    return never_allowed(g, "fmi3EvaluateDiscreteStates", "only in Event Mode, which this FMU never enters");
}
EXPORT fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *discreteStatesNeedUpdate,
                                           fmi3Boolean *terminateSimulation,
                                           fmi3Boolean *nominalsOfContinuousStatesChanged,
                                           fmi3Boolean *valuesOfContinuousStatesChanged,
                                           fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    GUARD(c);
    return never_allowed(g, "fmi3UpdateDiscreteStates", "only in Event Mode, which this FMU never enters");
}

/* -- getting and setting variable values ------------------------------------------------------- */
EXPORT fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 values[],
                                 size_t nValues) {
    GUARD(c);
    if (!allowed(g, M_GET, "fmi3GetFloat64") || !check_vars(g, "fmi3GetFloat64", vr, n, nValues, 'F', 0))
        return fmi3Error;
    if (n && !values) { glog(g, fmi3Error, "fmi3GetFloat64: NULL values"); return fmi3Error; }
    fmi3Status s = F.GetFloat64(g->inner, vr, n, values, nValues);
    if (s == fmi3OK)
        for (size_t i = 0; i < n; i++)
            if (isnan(values[i])) {
                glog(g, fmi3Error, "fmi3GetFloat64: %s is NaN%s%s", find_var(&g->t, vr[i])->name,
                     g->reason[0] ? "; the model's last error: " : "", g->reason);
                return fmi3Error;
            }
    return got(g, s);
}

#define GETTER(NAME, T, CODE) \
EXPORT fmi3Status fmi3Get##NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t n, T values[], size_t nValues) { \
    GUARD(c); \
    if (!allowed(g, M_GET, "fmi3Get" #NAME) || !check_vars(g, "fmi3Get" #NAME, vr, n, nValues, CODE, 0)) \
        return fmi3Error; \
    if (n && !values) { glog(g, fmi3Error, "fmi3Get" #NAME ": NULL values"); return fmi3Error; } \
    return got(g, F.Get##NAME(g->inner, vr, n, values, nValues)); \
}
GETTER(Int32, fmi3Int32, 'I')
GETTER(Int64, fmi3Int64, 'L')
GETTER(UInt64, fmi3UInt64, 'U')
GETTER(Boolean, fmi3Boolean, 'B')
GETTER(String, fmi3String, 'S')

/* RANGE: the kind of value check_range compares (0: none) */
#define SETTER(NAME, T, CODE, RANGE) \
EXPORT fmi3Status fmi3Set##NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const T values[], \
                                size_t nValues) { \
    GUARD(c); \
    if (!allowed(g, M_SET, "fmi3Set" #NAME) || !check_vars(g, "fmi3Set" #NAME, vr, n, nValues, CODE, 1)) \
        return fmi3Error; \
    if (n && !values) { glog(g, fmi3Error, "fmi3Set" #NAME ": NULL values"); return fmi3Error; } \
    if (RANGE && !check_range(g, "fmi3Set" #NAME, vr, n, values, RANGE)) return fmi3Error; \
    return settle(g, F.Set##NAME(g->inner, vr, n, values, nValues)); \
}
SETTER(Float64, fmi3Float64, 'F', 'd')
SETTER(Int32, fmi3Int32, 'I', 'i')
SETTER(Int64, fmi3Int64, 'L', 'l')
SETTER(UInt64, fmi3UInt64, 'U', 'u')
SETTER(Boolean, fmi3Boolean, 'B', 0)

EXPORT fmi3Status fmi3SetString(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3String values[],
                                size_t nValues) {
    GUARD(c);
    if (!allowed(g, M_SET, "fmi3SetString") || !check_vars(g, "fmi3SetString", vr, n, nValues, 'S', 1))
        return fmi3Error;
    for (size_t i = 0; i < n; i++)
        if (!values || !values[i]) {
            glog(g, fmi3Error, "fmi3SetString: NULL string for value reference %u", vr[i]);
            return fmi3Error;
        }
    return settle(g, F.SetString(g->inner, vr, n, values, nValues));
}

/* the types these FMUs have no variables of (pythonfmu3 would throw outside any try) */
#define NO_GETTER(NAME, T) \
EXPORT fmi3Status fmi3Get##NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t n, T values[], size_t nValues) { \
    GUARD(c); \
    return unsupported(g, "fmi3Get" #NAME, "this FMU has no " #NAME " variables"); \
}
#define NO_SETTER(NAME, T) \
EXPORT fmi3Status fmi3Set##NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const T values[], \
                                size_t nValues) { \
    GUARD(c); \
    return unsupported(g, "fmi3Set" #NAME, "this FMU has no " #NAME " variables"); \
}
NO_GETTER(Float32, fmi3Float32) NO_SETTER(Float32, fmi3Float32)
NO_GETTER(Int8, fmi3Int8) NO_SETTER(Int8, fmi3Int8)
NO_GETTER(UInt8, fmi3UInt8) NO_SETTER(UInt8, fmi3UInt8)
NO_GETTER(Int16, fmi3Int16) NO_SETTER(Int16, fmi3Int16)
NO_GETTER(UInt16, fmi3UInt16) NO_SETTER(UInt16, fmi3UInt16)
NO_GETTER(UInt32, fmi3UInt32) NO_SETTER(UInt32, fmi3UInt32)

EXPORT fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n, size_t valueSizes[],
                                fmi3Binary values[], size_t nValues) {
    GUARD(c);
    return unsupported(g, "fmi3GetBinary", "this FMU has no Binary variables");
}
EXPORT fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const size_t valueSizes[],
                                const fmi3Binary values[], size_t nValues) {
    GUARD(c);
    return unsupported(g, "fmi3SetBinary", "this FMU has no Binary variables");
}

/* -- clocks (none) -------------------------------------------------------------------------- */
#define NO_CLOCKS "this FMU has no clocks"
EXPORT fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Clock values[]) {
    GUARD(c);
    return unsupported(g, "fmi3GetClock", NO_CLOCKS);
}
EXPORT fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Clock values[]) {
    GUARD(c);
    return unsupported(g, "fmi3SetClock", NO_CLOCKS);
}
EXPORT fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                         fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    GUARD(c);
    return unsupported(g, "fmi3GetIntervalDecimal", NO_CLOCKS);
}
EXPORT fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                          fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                          fmi3IntervalQualifier qualifiers[]) {
    GUARD(c);
    return unsupported(g, "fmi3GetIntervalFraction", NO_CLOCKS);
}
EXPORT fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 shifts[]) {
    GUARD(c);
    return unsupported(g, "fmi3GetShiftDecimal", NO_CLOCKS);
}
EXPORT fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 counters[],
                                       fmi3UInt64 resolutions[]) {
    GUARD(c);
    return unsupported(g, "fmi3GetShiftFraction", NO_CLOCKS);
}
EXPORT fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                         const fmi3Float64 intervals[]) {
    GUARD(c);
    return unsupported(g, "fmi3SetIntervalDecimal", NO_CLOCKS);
}
EXPORT fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                          const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    GUARD(c);
    return unsupported(g, "fmi3SetIntervalFraction", NO_CLOCKS);
}
EXPORT fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                      const fmi3Float64 shifts[]) {
    GUARD(c);
    return unsupported(g, "fmi3SetShiftDecimal", NO_CLOCKS);
}
EXPORT fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                       const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    GUARD(c);
    return unsupported(g, "fmi3SetShiftFraction", NO_CLOCKS);
}
EXPORT fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clockReference,
                                             fmi3Float64 activationTime) {
    GUARD(c);
    return unsupported(g, "fmi3ActivateModelPartition", "Scheduled Execution only; " NO_CLOCKS);
}

/* -- dependencies and derivatives (not provided) ---------------------------------------------- */
EXPORT fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference valueReference,
                                                      size_t *nDependencies) {
    GUARD(c);
    return unsupported(g, "fmi3GetNumberOfVariableDependencies", "providesPerElementDependencies = false");
}
EXPORT fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dependent,
                                              size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                              size_t elementIndicesOfIndependents[],
                                              fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    GUARD(c);
    return unsupported(g, "fmi3GetVariableDependencies", "providesPerElementDependencies = false");
}
EXPORT fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                               const fmi3ValueReference knowns[], size_t nKnowns,
                                               const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                               size_t nSensitivity) {
    GUARD(c);
    return unsupported(g, "fmi3GetDirectionalDerivative", "providesDirectionalDerivatives = false");
}
EXPORT fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                           const fmi3ValueReference knowns[], size_t nKnowns,
                                           const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                           size_t nSensitivity) {
    GUARD(c);
    return unsupported(g, "fmi3GetAdjointDerivative", "providesAdjointDerivatives = false");
}
EXPORT fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                           const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    GUARD(c);
    return unsupported(g, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder = 0");
}

/* -- Model Exchange functions ("can only be called in Model Exchange") ------------------------- */
#define ME_ONLY "Model Exchange only; this is a co-simulation instance"
EXPORT fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) {
    GUARD(c);
    return unsupported(g, "fmi3EnterContinuousTimeMode", ME_ONLY);
}
EXPORT fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                              fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    GUARD(c);
    return unsupported(g, "fmi3CompletedIntegratorStep", ME_ONLY);
}
EXPORT fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 time) {
    GUARD(c);
    return unsupported(g, "fmi3SetTime", ME_ONLY);
}
EXPORT fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 continuousStates[],
                                          size_t nContinuousStates) {
    GUARD(c);
    return unsupported(g, "fmi3SetContinuousStates", ME_ONLY);
}
EXPORT fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 derivatives[],
                                                    size_t nContinuousStates) {
    GUARD(c);
    return unsupported(g, "fmi3GetContinuousStateDerivatives", ME_ONLY);
}
EXPORT fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    GUARD(c);
    return unsupported(g, "fmi3GetEventIndicators", ME_ONLY);
}
EXPORT fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    GUARD(c);
    return unsupported(g, "fmi3GetContinuousStates", ME_ONLY);
}
EXPORT fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 nominals[],
                                                    size_t nContinuousStates) {
    GUARD(c);
    return unsupported(g, "fmi3GetNominalsOfContinuousStates", ME_ONLY);
}
EXPORT fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *nEventIndicators) {
    GUARD(c);
    return unsupported(g, "fmi3GetNumberOfEventIndicators", ME_ONLY);
}
EXPORT fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *nContinuousStates) {
    GUARD(c);
    return unsupported(g, "fmi3GetNumberOfContinuousStates", ME_ONLY);
}

/* -- FMU states --------------------------------------------------------------------------------- */
EXPORT fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *state) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi3GetFMUState")) return fmi3Error;
    if (!state) { glog(g, fmi3Error, "fmi3GetFMUState: NULL state pointer"); return fmi3Error; }
    GState *existing = find_state(*state);
    fmi3FMUState inner = NULL;
    fmi3Status s = settle(g, F.GetFMUState(g->inner, &inner));
    if (s > fmi3Warning) return s;
    if (existing && strcmp(existing->guid, g->t.guid) == 0) {       /* overwrite the given state */
        fmi3FMUState old = existing->inner;
        F.FreeFMUState(g->inner, &old);
        existing->inner = inner;
        existing->saved_state = g->state;
        return s;
    }
    GState *w = new_state(g->t.guid, g->state, inner);
    if (!w) { F.FreeFMUState(g->inner, &inner); glog(g, fmi3Error, "fmi3GetFMUState: out of memory"); return fmi3Error; }
    *state = w;
    return s;
}

EXPORT fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState state) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi3SetFMUState")) return fmi3Error;
    GState *w = checked_state(g, "fmi3SetFMUState", state);
    if (!w) return fmi3Error;
    int before = g->state;
    fmi3Status s = F.SetFMUState(g->inner, w->inner);
    if (s == fmi3OK && g->worst >= fmi3Error) return fmi3Error;      /* the model refused it, unchanged */
    s = settle(g, s);
    if (s <= fmi3Warning) g->state = w->saved_state;
    else if (s == fmi3Error) g->state = before;
    return s;
}

EXPORT fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *state) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi3FreeFMUState")) return fmi3Error;
    if (!state) { glog(g, fmi3Error, "fmi3FreeFMUState: NULL state pointer"); return fmi3Error; }
    if (!*state) return fmi3OK;
    GState *w = checked_state(g, "fmi3FreeFMUState", *state);
    if (!w) return fmi3Error;
    fmi3FMUState inner = w->inner;
    fmi3Status s = settle(g, F.FreeFMUState(g->inner, &inner));
    delete_state(w);
    *state = NULL;
    return s;
}

EXPORT fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState state, size_t *size) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi3SerializedFMUStateSize")) return fmi3Error;
    GState *w = checked_state(g, "fmi3SerializedFMUStateSize", state);
    if (!w) return fmi3Error;
    if (!size) { glog(g, fmi3Error, "fmi3SerializedFMUStateSize: NULL size pointer"); return fmi3Error; }
    size_t n = 0;
    fmi3Status s = settle(g, F.SerializedFMUStateSize(g->inner, w->inner, &n));
    if (s <= fmi3Warning) *size = n + SER_HEADER;
    return s;
}

EXPORT fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState state, fmi3Byte bytes[], size_t size) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi3SerializeFMUState")) return fmi3Error;
    GState *w = checked_state(g, "fmi3SerializeFMUState", state);
    if (!w) return fmi3Error;
    size_t n = 0;
    if (F.SerializedFMUStateSize(g->inner, w->inner, &n) != fmi3OK || !bytes || size != n + SER_HEADER) {
        glog(g, fmi3Error, "fmi3SerializeFMUState: buffer of %zu bytes, the state needs %zu", size, n + SER_HEADER);
        return fmi3Error;
    }
    fmi3Status s = settle(g, F.SerializeFMUState(g->inner, w->inner, bytes + SER_HEADER, n));
    if (s > fmi3Warning) return s;
    ser_write_header(bytes, SER_MAGIC, g->t.guid, n, w->saved_state);
    return s;
}

EXPORT fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte bytes[], size_t size, fmi3FMUState *state) {
    GUARD(c);
    if (!allowed(g, M_ALL, "fmi3DeserializeFMUState")) return fmi3Error;
    if (!state || (!bytes && size)) { glog(g, fmi3Error, "fmi3DeserializeFMUState: NULL pointer"); return fmi3Error; }
    char msg[1024];
    size_t len;
    int saved;
    if (!ser_check_msg(msg, sizeof msg, "fmi3DeserializeFMUState", bytes, size, SER_MAGIC, g->t.guid, M_ALL, &len,
                       &saved)) {
        glog(g, fmi3Error, "%s", msg);
        return fmi3Error;
    }
    fmi3FMUState inner = NULL;
    fmi3Status s = settle(g, F.DeserializeFMUState(g->inner, bytes + SER_HEADER, len, &inner));
    if (s > fmi3Warning) return s;
    GState *w = new_state(g->t.guid, saved, inner);
    if (!w) return fmi3Error;
    *state = w;
    return s;
}

/* -- the step ---------------------------------------------------------------------------------- */
EXPORT fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                             fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                             fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                             fmi3Float64 *lastSuccessfulTime) {
    GUARD(c);
    if (!allowed(g, S_STEP, "fmi3DoStep")) return fmi3Error;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime) {
        glog(g, fmi3Error, "fmi3DoStep: NULL out-argument (eventHandlingNeeded, terminateSimulation, earlyReturn and "
             "lastSuccessfulTime must point to variables)");
        return fmi3Error;
    }
    double t = currentCommunicationPoint, h = communicationStepSize;
    if (!isfinite(t) || !isfinite(h) || !(h > 0)) {
        glog(g, fmi3Error, "fmi3DoStep: currentCommunicationPoint %g, communicationStepSize %g: need finite values "
             "and a step size > 0", t, h);
        return fmi3Error;
    }
    /* pythonfmu3 writes some of these, some of the time: it gets its own */
    fmi3Boolean inner_event = fmi3False, inner_terminate = fmi3False, inner_early = fmi3False;
    fmi3Float64 inner_time = t;
    fmi3Status s = F.DoStep(g->inner, t, h, noSetFMUStatePriorToCurrentPoint, &inner_event, &inner_terminate,
                            &inner_early, &inner_time);
    /* no events (eventModeUsed = false), never early (every step is completed or discarded) and
     * these models never end the simulation themselves */
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    if (s == fmi3OK && g->worst >= fmi3Error) s = fmi3Discard;
    if (s <= fmi3Warning) { *lastSuccessfulTime = t + h; return s; }
    *lastSuccessfulTime = t;
    if (s == fmi3Discard) return s;          /* still Step Mode: the FMU is as before the call */
    return settle(g, s);
}
