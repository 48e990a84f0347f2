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
 *  - FMU states are wrapped and serialized states carry a checked header (guard_core.c);
 *  - after fmi3Fatal no call reaches pythonfmu3 again: every later call is fmi3Error,
 *    fmi3FreeInstance frees only this side;
 *  - the Python runtime is guard_core.c's: a libpython loaded in hosts without one, one thread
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
#define _GNU_SOURCE                     /* strdup */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "guard_core.h"

/* The FMI 3.0 types and function prototypes from the standard's own headers (fmi3/, 2-clause
 * BSD, Modelica Association; the copies fmpy 0.3.32 ships): every function of fmi3Functions.h
 * is defined below and must match its prototype there; the inner library's functions are
 * reached through the standard's function types. This file is the FMI 3.0 entry points only:
 * each translates its call to the guard's core (guard_core.h, guard_core.c: the instance, the
 * state machine's checks, the messages, the FMU states, the Python runtime), which it is
 * compiled together with (build_guard.sh). */
#include "fmi3Functions.h"

_Static_assert((int)fmi3OK == OK && (int)fmi3Warning == Warning && (int)fmi3Discard == Discard
               && (int)fmi3Error == Error && (int)fmi3Fatal == Fatal, "the core's status codes are FMI 3.0's");

/* The experiment channel: the one value reference a guard sends that no host may. pythonfmu3
 * never hands the arguments of fmi3EnterInitializationMode to the model (and never calls its
 * setup_experiment), so before forwarding that call the guard calls the inner
 *     fmi3SetFloat64(inner, {EXPERIMENT_VR}, 1, {startTime, stopTime or NaN, tolerance or NaN, interface}, 4)
 * (interface: 1 for a Model Exchange instance, 0 for co-simulation) and the models' set_float64
 * recognises it. INT32_MAX: pythonfmu3 passes value references to
 * Python as a C int (Py_BuildValue("i")), so a larger one would arrive negative; the build never
 * numbers a variable so high, so the rules table never lists it and a host using it is refused
 * as an unknown value reference by the normal checks. */
#define EXPERIMENT_VR 2147483647u

/* -- the states (guard_core.h; see above: no stepFailed) in which each function is allowed ----- */
#define M_CS (S_INSTANTIATED | S_INIT | S_STEP | S_TERMINATED | S_ERROR)    /* a co-simulation instance's */
#define M_ME (S_INSTANTIATED | S_INIT | S_EVENT | S_CONT | S_TERMINATED | S_ERROR)   /* a Model Exchange one's */
#define M_ALL (M_CS | M_ME)                     /* FMU State Settable: every state but fatal */
#define M_GET M_ALL
#define M_SET (S_INSTANTIATED | S_INIT | S_STEP | S_EVENT | S_CONT)
#define M_SET_DISCRETE (M_SET & ~S_CONT)        /* no Int/Boolean/String set in Continuous-Time Mode (3.2.1) */
#define M_ME_GET (S_INIT | S_EVENT | S_CONT | S_TERMINATED | S_ERROR)   /* states, derivatives, nominals */

/* -- the inner library (pythonfmu3) ------------------------------------------------------- */
static struct {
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
    fmi3InstantiateModelExchangeTYPE *InstantiateModelExchange;
    fmi3SetTimeTYPE *SetTime;
    fmi3SetContinuousStatesTYPE *SetContinuousStates;
    fmi3GetContinuousStatesTYPE *GetContinuousStates;
    fmi3GetContinuousStateDerivativesTYPE *GetContinuousStateDerivatives;
    fmi3GetNominalsOfContinuousStatesTYPE *GetNominalsOfContinuousStates;
} F;

#define SYM(field) {"fmi3" #field, (void **)&F.field}
static const Sym SYMS[] = {
    SYM(InstantiateCoSimulation), SYM(FreeInstance), SYM(SetDebugLogging),
    SYM(EnterInitializationMode), SYM(ExitInitializationMode), SYM(Terminate), SYM(Reset),
    SYM(GetFloat64), SYM(GetInt32), SYM(GetInt64), SYM(GetUInt64), SYM(GetBoolean), SYM(GetString),
    SYM(SetFloat64), SYM(SetInt32), SYM(SetInt64), SYM(SetUInt64), SYM(SetBoolean), SYM(SetString),
    SYM(GetFMUState), SYM(SetFMUState), SYM(FreeFMUState), SYM(SerializedFMUStateSize),
    SYM(SerializeFMUState), SYM(DeserializeFMUState), SYM(DoStep), SYM(InstantiateModelExchange), SYM(SetTime),
    SYM(SetContinuousStates), SYM(GetContinuousStates), SYM(GetContinuousStateDerivatives),
    SYM(GetNominalsOfContinuousStates),
};
#undef SYM

/* the core's view of the inner FMU-state functions */
static void free_instance(void *inner) { F.FreeInstance(inner); }
static Status get_state(void *inner, void **state) { return F.GetFMUState(inner, state); }
static Status set_state(void *inner, void *state) { return F.SetFMUState(inner, state); }
static Status free_state(void *inner, void **state) { return F.FreeFMUState(inner, state); }
static Status state_size(void *inner, void *state, size_t *size) { return F.SerializedFMUStateSize(inner, state, size); }
static Status serialize(void *inner, void *state, unsigned char *bytes, size_t size) {
    return F.SerializeFMUState(inner, state, bytes, size);
}
static Status deserialize(void *inner, const unsigned char *bytes, size_t size, void **state) {
    return F.DeserializeFMUState(inner, bytes, size, state);
}

/* -- an instance: the core's and FMI 3.0's own ------------------------------------------------ */
typedef struct {
    Guard core;                         /* first: the core's Guard * is this */
    fmi3InstanceEnvironment env;        /* the host's */
    fmi3LogMessageCallback host_log;    /* the host's, may be NULL */
    int me;                             /* a Model Exchange instance (else co-simulation) */
    int log_all;                        /* every category on (loggingOn, fmi3SetDebugLogging(.., 0, ..)) */
    char **cats;                        /* else only these (fmi3SetDebugLogging with categories) */
    size_t ncats;
} Guard3;
#define G3(g) ((Guard3 *)(g))

/* -- messages ------------------------------------------------------------------------------- */
/* pythonfmu3 filters nothing but by the categories given to it, and a model's error logged under
 * a category the host did not turn on would never reach the guard: pythonfmu3 always gets every
 * category (nCategories = 0) and the guard applies the host's choice on the way out (the
 * standard, 2.3.1 fmi3SetDebugLogging: only categories turned on; errors "regardless of the
 * current logging settings", 2.2.3). The FMI 3.0 callback is not printf-style: messages go
 * out as they are. */
static int category_on(const Guard3 *x, const char *category) {
    if (!x->ncats) return x->log_all;
    for (size_t i = 0; i < x->ncats; i++)
        if (strcmp(x->cats[i], category) == 0) return 1;
    return 0;
}

static void forward(Guard *g, fmi3Status status, const char *category, const char *msg) {
    Guard3 *x = G3(g);
    if (!logger_usable((const void *)x->host_log)) return;   /* none, or Python's and Python gone */
    if (status < fmi3Error && !category_on(x, category)) return;
    x->host_log(x->env, status, category, msg);
}

static void say(Guard *g, Status status, const char *msg) {
    forward(g, status, status >= Error ? "logStatusError" : status == Warning ? "logStatusWarning" : "logAll", msg);
}

static void guard_logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    Guard *g = env;
    if (!g) return;
    guard_heard(g, status, message);
    forward(g, status, category ? category : "", message ? message : "");
}

static void clear_categories(Guard *g) {
    Guard3 *x = G3(g);
    for (size_t i = 0; i < x->ncats; i++) free(x->cats[i]);
    free(x->cats);
    x->cats = NULL;
    x->ncats = 0;
}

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

static const Version FMI3 = {
    .prefix = "fmi3", .inner_name = "pythonfmu3", .token_word = "instantiationToken", .uri = 0,
    .ser_magic = "CSTRFMU3", .settable = M_ALL, .enum_as = 'L',   /* Enumerations go through Int64 */
    .state_names = {"Instantiated", "Initialization Mode", "Step Mode", NULL, "Terminated",
                    "Terminated (after fmi3Error)", "fatal", "Event Mode", "Continuous-Time Mode"},
    .type_name = type_name, .say = say, .free_own = clear_categories,
    .syms = SYMS, .nsyms = sizeof SYMS / sizeof *SYMS,
    .free_instance = free_instance, .get_state = get_state, .set_state = set_state, .free_state = free_state,
    .state_size = state_size, .serialize = serialize, .deserialize = deserialize,
};

/* -- common checks ------------------------------------------------------------------------ */
/* a function of the state machine that is allowed in no state these FMUs reach */
static fmi3Status never_allowed(Guard *g, const char *fn, const char *why) {
    if (!allowed(g, M_ALL, fn)) return fmi3Error;        /* after fatal: that message */
    glog(g, Error, "%s is not allowed in state %s (%s)", fn, state_name(g, g->state), why);
    return fmi3Error;
}

/* a function these FMUs do not support: answered here, never forwarded (pythonfmu3 would throw
 * outside any try for most, aborting the host) */
static fmi3Status unsupported(Guard *g, const char *fn, const char *why) {
    glog(g, Error, "%s is not supported (%s)", fn, why);
    return fmi3Error;
}

/* value references known, of this type, settable now (setting), one value each */
static int check_values(Guard *g, const char *fn, const fmi3ValueReference vr[], size_t n, size_t nValues, char type,
                        int setting) {
    if (nValues != n) {
        glog(g, Error, "%s: nValues = %zu for %zu value references (these FMUs have no array variables)", fn,
             nValues, n);
        return 0;
    }
    return check_vars(g, fn, vr, n, type, setting);
}

/* ================================ the FMI 3.0 functions ================================== */

/* -- inquire version, instantiation, logging ------------------------------------------------ */
EXPORT const char *fmi3GetVersion(void) { return fmi3Version; }

/* before an instance exists: said through the callback the host gave, if any */
static void say_before(fmi3InstanceEnvironment env, fmi3LogMessageCallback log, const char *msg) {
    if (logger_usable((const void *)log)) log(env, fmi3Error, "logStatusError", msg);
}


EXPORT fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                                      fmi3String resourcePath, fmi3Boolean visible,
                                                      fmi3Boolean loggingOn,
                                                      fmi3InstanceEnvironment instanceEnvironment,
                                                      fmi3LogMessageCallback logMessage,
                                                      fmi3ClockUpdateCallback clockUpdate,
                                                      fmi3LockPreemptionCallback lockPreemption,
                                                      fmi3UnlockPreemptionCallback unlockPreemption) {
    say_before(instanceEnvironment, logMessage, "fmi3InstantiateScheduledExecution: this FMU is for co-simulation only "
        "(no <ScheduledExecution> in its modelDescription.xml); use fmi3InstantiateCoSimulation");
    return NULL;
}

typedef struct { fmi3String name, token; fmi3Boolean visible, loggingOn; } Call;

static void *instantiate_inner(Guard *g, const char *uri, void *ctx) {
    const Call *a = ctx;
    if (G3(g)->me) return F.InstantiateModelExchange(a->name, a->token, uri, a->visible, a->loggingOn, g, guard_logger);
    return F.InstantiateCoSimulation(a->name, a->token, uri, a->visible, a->loggingOn, fmi3False, fmi3False, NULL, 0,
                                     g, guard_logger, NULL);
}

/* a new instance of the interface (me), the host's callbacks kept; NULL (said) if out of memory */
static Guard *new_instance(const char *fn, fmi3String instanceName, int me, fmi3Boolean loggingOn,
                           fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage) {
    Guard *g = guard_new(sizeof(Guard3), &FMI3, instanceName);
    if (!g) {
        char msg[160];
        snprintf(msg, sizeof msg, "%s: out of memory", fn);
        say_before(instanceEnvironment, logMessage, msg);
        return NULL;
    }
    Guard3 *x = G3(g);
    x->env = instanceEnvironment;
    x->host_log = logMessage;
    x->log_all = loggingOn ? 1 : 0;
    x->me = me;
    g->modes = me ? M_ME : M_CS;
    return g;
}

/* "must be a non empty string (... at least one character that is not a white space)", 2.3.1;
 * pythonfmu3 would make a std::string of a NULL */
static int name_ok(Guard *g, const char *fn, fmi3String instanceName) {
    size_t blank = instanceName ? strspn(instanceName, " \t\r\n\v\f") : 0;
    if (instanceName && instanceName[blank]) return 1;
    glog(g, Error, "%s: the instanceName must be a non-empty string", fn);
    return 0;
}

EXPORT fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                                 fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                                 fmi3InstanceEnvironment instanceEnvironment,
                                                 fmi3LogMessageCallback logMessage) {
    Guard *g = new_instance(__func__, instanceName, 1, loggingOn, instanceEnvironment, logMessage);
    if (!g) return NULL;
    if (!name_ok(g, __func__, instanceName)) { guard_discard(g); return NULL; }
    Call call = {instanceName, instantiationToken, visible, loggingOn};
    /* the core refuses an FMU without <ModelExchange> (its rules table has no "me" line) */
    return guard_instantiate(g, __func__, resourcePath, instantiationToken, 1, instantiate_inner, &call);
}

EXPORT fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                                fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                                fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                                const fmi3ValueReference requiredIntermediateVariables[],
                                                size_t nRequiredIntermediateVariables,
                                                fmi3InstanceEnvironment instanceEnvironment,
                                                fmi3LogMessageCallback logMessage,
                                                fmi3IntermediateUpdateCallback intermediateUpdate) {
    Guard *g = new_instance(__func__, instanceName, 0, loggingOn, instanceEnvironment, logMessage);
    if (!g) return NULL;
    if (!name_ok(g, __func__, instanceName)) goto fail;
    if (eventModeUsed) {
        glog(g, Error, "fmi3InstantiateCoSimulation: eventModeUsed = true, but this FMU has no Event Mode "
             "(hasEventMode = false)");
        goto fail;
    }
    if (nRequiredIntermediateVariables) {
        glog(g, Error, "fmi3InstantiateCoSimulation: %zu required intermediate variables, but this FMU has none "
             "(no variable with intermediateUpdate = true)", nRequiredIntermediateVariables);
        goto fail;
    }
    /* earlyReturnAllowed: harmless, these FMUs never return early (earlyReturn is always false) */
    Call call = {instanceName, instantiationToken, visible, loggingOn};
    /* pythonfmu3 makes its interpreter state (PyState) before the model, so even an instantiation
     * that fails leaves one to drop before its exit-time destructors (state_first) */
    return guard_instantiate(g, __func__, resourcePath, instantiationToken, 1, instantiate_inner, &call);
fail:
    guard_discard(g);
    return NULL;
}

EXPORT void fmi3FreeInstance(fmi3Instance c) { guard_free(c, __func__); }

EXPORT fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean loggingOn, size_t nCategories,
                                      const fmi3String categories[]) {
    GUARD(c, fmi3Status);
    Guard3 *x = G3(g);
    if (!allowed(g, M_ALL, "fmi3SetDebugLogging")) return fmi3Error;
    if (nCategories && !categories) {
        glog(g, Error, "fmi3SetDebugLogging: NULL categories for nCategories = %zu", nCategories);
        return fmi3Error;
    }
    for (size_t i = 0; i < nCategories; i++)
        if (!categories[i]) { glog(g, Error, "fmi3SetDebugLogging: category %zu is NULL", i); return fmi3Error; }
    if (!nCategories) {
        clear_categories(g);
        x->log_all = loggingOn ? 1 : 0;
    } else if (loggingOn) {                     /* these on: from now on only the ones listed */
        for (size_t i = 0; i < nCategories; i++) {
            if (x->ncats && category_on(x, categories[i])) continue;
            char **more = realloc(x->cats, (x->ncats + 1) * sizeof *more);
            char *copy = strdup(categories[i]);
            if (!more || !copy) { free(copy); if (more) x->cats = more; glog(g, Error, "fmi3SetDebugLogging: out of memory"); return fmi3Error; }
            x->cats = more;
            x->cats[x->ncats++] = copy;
        }
    } else {                                    /* these off */
        for (size_t i = 0; i < nCategories; i++)
            for (size_t k = 0; k < x->ncats; k++)
                if (strcmp(x->cats[k], categories[i]) == 0) {
                    free(x->cats[k]);
                    x->cats[k] = x->cats[--x->ncats];
                    break;
                }
        if (!x->ncats) x->log_all = 0;
    }
    /* pythonfmu3: debug messages on when any category is, every category (see forward) */
    return settle(g, F.SetDebugLogging(g->inner, x->log_all || x->ncats ? fmi3True : fmi3False, 0, NULL));
}

/* -- initialization, termination, reset ---------------------------------------------------- */
EXPORT fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                              fmi3Float64 startTime, fmi3Boolean stopTimeDefined,
                                              fmi3Float64 stopTime) {
    GUARD(c, fmi3Status);
    if (!allowed(g, S_INSTANTIATED, "fmi3EnterInitializationMode")) return fmi3Error;
    if (!isfinite(startTime) || (stopTimeDefined && !(stopTime >= startTime))
        || (toleranceDefined && !(tolerance > 0 && tolerance < 1))) {
        glog(g, Error, "fmi3EnterInitializationMode: start %g, stop %g%s, tolerance %g%s: need a finite start, "
             "stop >= start, 0 < tolerance < 1", startTime, stopTime, stopTimeDefined ? "" : " (undefined)",
             tolerance, toleranceDefined ? "" : " (undefined)");
        return fmi3Error;
    }
    const fmi3ValueReference vr[1] = {EXPERIMENT_VR};
    const fmi3Float64 experiment[4] = {startTime, stopTimeDefined ? stopTime : NAN, toleranceDefined ? tolerance : NAN,
                                       G3(g)->me ? 1.0 : 0.0};
    fmi3Status s = settle(g, F.SetFloat64(g->inner, vr, 1, experiment, 4));
    if (s > fmi3Warning) return s;
    fmi3Status s2 = moved(g, F.EnterInitializationMode(g->inner, toleranceDefined, tolerance, startTime,
                                                        stopTimeDefined, stopTime), S_INIT);
    return s2 > s ? s2 : s;
}

EXPORT fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    GUARD(c, fmi3Status);
    if (!allowed(g, S_INIT, "fmi3ExitInitializationMode")) return fmi3Error;
    /* co-simulation: Step Mode (eventModeUsed = false); Model Exchange: Event Mode (3.2.1) */
    return moved(g, F.ExitInitializationMode(g->inner), G3(g)->me ? S_EVENT : S_STEP);
}

EXPORT fmi3Status fmi3Terminate(fmi3Instance c) {
    GUARD(c, fmi3Status);
    if (!allowed(g, S_STEP | S_EVENT | S_CONT, "fmi3Terminate")) return fmi3Error;
    return moved(g, F.Terminate(g->inner), S_TERMINATED);
}

EXPORT fmi3Status fmi3Reset(fmi3Instance c) {
    GUARD(c, fmi3Status);
    if (!allowed(g, M_ALL, "fmi3Reset")) return fmi3Error;
    return moved(g, F.Reset(g->inner), S_INSTANTIATED);
}

/* -- the modes these FMUs never enter ---------------------------------------------------------- */
EXPORT fmi3Status fmi3EnterEventMode(fmi3Instance c) {
    GUARD(c, fmi3Status);
    if (!G3(g)->me) return never_allowed(g, "fmi3EnterEventMode", "eventModeUsed = false: this FMU has no Event Mode");
    if (!allowed(g, S_CONT, "fmi3EnterEventMode")) return fmi3Error;
    g->state = S_EVENT;                 /* pythonfmu3's only flips a state of its own */
    return fmi3OK;
}
EXPORT fmi3Status fmi3EnterStepMode(fmi3Instance c) {
    GUARD(c, fmi3Status);
    return never_allowed(g, "fmi3EnterStepMode", "only in Event Mode, which this FMU never enters");
}
EXPORT fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) {
    GUARD(c, fmi3Status);
    return never_allowed(g, "fmi3EnterConfigurationMode", "this FMU has no structural parameters");
}
EXPORT fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) {
    GUARD(c, fmi3Status);
    return never_allowed(g, "fmi3ExitConfigurationMode",
                         "only in Configuration Mode or Reconfiguration Mode, which this FMU never enters");
}
EXPORT fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) {
    GUARD(c, fmi3Status);
    return never_allowed(g, "fmi3EvaluateDiscreteStates", "only in Event Mode, which this FMU never enters");
}
EXPORT fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *discreteStatesNeedUpdate,
                                           fmi3Boolean *terminateSimulation,
                                           fmi3Boolean *nominalsOfContinuousStatesChanged,
                                           fmi3Boolean *valuesOfContinuousStatesChanged,
                                           fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    GUARD(c, fmi3Status);
    if (!G3(g)->me)
        return never_allowed(g, "fmi3UpdateDiscreteStates", "only in Event Mode, which this FMU never enters");
    if (!allowed(g, S_EVENT, "fmi3UpdateDiscreteStates")) return fmi3Error;
    if (!discreteStatesNeedUpdate || !terminateSimulation || !nominalsOfContinuousStatesChanged
        || !valuesOfContinuousStatesChanged || !nextEventTimeDefined || !nextEventTime) {
        glog(g, Error, "fmi3UpdateDiscreteStates: NULL out-argument (all six must point to variables)");
        return fmi3Error;
    }
    /* these models have no discrete states, no events and never end the simulation: nothing to
     * update, answered here (pythonfmu3's reads attribute names its own mixin does not have) */
    *discreteStatesNeedUpdate = *terminateSimulation = *nominalsOfContinuousStatesChanged = fmi3False;
    *valuesOfContinuousStatesChanged = *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    return fmi3OK;
}

/* -- getting and setting variable values ------------------------------------------------------- */
EXPORT fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 values[],
                                 size_t nValues) {
    GUARD(c, fmi3Status);
    if (!allowed(g, M_GET, "fmi3GetFloat64") || !check_values(g, "fmi3GetFloat64", vr, n, nValues, 'F', 0))
        return fmi3Error;
    if (n && !values) { glog(g, Error, "fmi3GetFloat64: NULL values"); return fmi3Error; }
    fmi3Status s = F.GetFloat64(g->inner, vr, n, values, nValues);
    if (s == fmi3OK)
        for (size_t i = 0; i < n; i++)
            if (isnan(values[i])) {
                glog(g, Error, "fmi3GetFloat64: %s is NaN%s%s", find_var(&g->t, vr[i])->name,
                     g->reason[0] ? "; the model's last error: " : "", g->reason);
                return fmi3Error;
            }
    return got(g, s);
}

#define GETTER(NAME, T, CODE) \
EXPORT fmi3Status fmi3Get##NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t n, T values[], size_t nValues) { \
    GUARD(c, fmi3Status); \
    if (!allowed(g, M_GET, "fmi3Get" #NAME) || !check_values(g, "fmi3Get" #NAME, vr, n, nValues, CODE, 0)) \
        return fmi3Error; \
    if (n && !values) { glog(g, Error, "fmi3Get" #NAME ": NULL values"); return fmi3Error; } \
    return got(g, F.Get##NAME(g->inner, vr, n, values, nValues)); \
}
GETTER(Int32, fmi3Int32, 'I')
GETTER(Int64, fmi3Int64, 'L')
GETTER(UInt64, fmi3UInt64, 'U')
GETTER(Boolean, fmi3Boolean, 'B')
GETTER(String, fmi3String, 'S')

/* RANGE: the kind of value check_range compares (0: none); MASK: the states it is allowed in */
#define SETTER(NAME, T, CODE, RANGE, MASK) \
EXPORT fmi3Status fmi3Set##NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const T values[], \
                                size_t nValues) { \
    GUARD(c, fmi3Status); \
    if (!allowed(g, MASK, "fmi3Set" #NAME) || !check_values(g, "fmi3Set" #NAME, vr, n, nValues, CODE, 1)) \
        return fmi3Error; \
    if (n && !values) { glog(g, Error, "fmi3Set" #NAME ": NULL values"); return fmi3Error; } \
    if (RANGE && !check_range(g, "fmi3Set" #NAME, vr, n, values, RANGE)) return fmi3Error; \
    return settle(g, F.Set##NAME(g->inner, vr, n, values, nValues)); \
}
SETTER(Float64, fmi3Float64, 'F', 'd', M_SET)
SETTER(Int32, fmi3Int32, 'I', 'i', M_SET_DISCRETE)
SETTER(Int64, fmi3Int64, 'L', 'l', M_SET_DISCRETE)
SETTER(UInt64, fmi3UInt64, 'U', 'u', M_SET_DISCRETE)
SETTER(Boolean, fmi3Boolean, 'B', 0, M_SET_DISCRETE)

EXPORT fmi3Status fmi3SetString(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3String values[],
                                size_t nValues) {
    GUARD(c, fmi3Status);
    if (!allowed(g, M_SET_DISCRETE, "fmi3SetString") || !check_values(g, "fmi3SetString", vr, n, nValues, 'S', 1))
        return fmi3Error;
    for (size_t i = 0; i < n; i++)
        if (!values || !values[i]) {
            glog(g, Error, "fmi3SetString: NULL string for value reference %u", vr[i]);
            return fmi3Error;
        }
    return settle(g, F.SetString(g->inner, vr, n, values, nValues));
}

/* the types these FMUs have no variables of (pythonfmu3 would throw outside any try) */
#define NO_GETTER(NAME, T) \
EXPORT fmi3Status fmi3Get##NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t n, T values[], size_t nValues) { \
    GUARD(c, fmi3Status); \
    return unsupported(g, "fmi3Get" #NAME, "this FMU has no " #NAME " variables"); \
}
#define NO_SETTER(NAME, T) \
EXPORT fmi3Status fmi3Set##NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const T values[], \
                                size_t nValues) { \
    GUARD(c, fmi3Status); \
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
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3GetBinary", "this FMU has no Binary variables");
}
EXPORT fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const size_t valueSizes[],
                                const fmi3Binary values[], size_t nValues) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3SetBinary", "this FMU has no Binary variables");
}

/* -- clocks (none) -------------------------------------------------------------------------- */
#define NO_CLOCKS "this FMU has no clocks"
EXPORT fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Clock values[]) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3GetClock", NO_CLOCKS);
}
EXPORT fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Clock values[]) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3SetClock", NO_CLOCKS);
}
EXPORT fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                         fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3GetIntervalDecimal", NO_CLOCKS);
}
EXPORT fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                          fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                          fmi3IntervalQualifier qualifiers[]) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3GetIntervalFraction", NO_CLOCKS);
}
EXPORT fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 shifts[]) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3GetShiftDecimal", NO_CLOCKS);
}
EXPORT fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 counters[],
                                       fmi3UInt64 resolutions[]) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3GetShiftFraction", NO_CLOCKS);
}
EXPORT fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                         const fmi3Float64 intervals[]) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3SetIntervalDecimal", NO_CLOCKS);
}
EXPORT fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                          const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3SetIntervalFraction", NO_CLOCKS);
}
EXPORT fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                      const fmi3Float64 shifts[]) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3SetShiftDecimal", NO_CLOCKS);
}
EXPORT fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                       const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3SetShiftFraction", NO_CLOCKS);
}
EXPORT fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clockReference,
                                             fmi3Float64 activationTime) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3ActivateModelPartition", "Scheduled Execution only; " NO_CLOCKS);
}

/* -- dependencies and derivatives (not provided) ---------------------------------------------- */
EXPORT fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference valueReference,
                                                      size_t *nDependencies) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3GetNumberOfVariableDependencies", "providesPerElementDependencies = false");
}
EXPORT fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dependent,
                                              size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                              size_t elementIndicesOfIndependents[],
                                              fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3GetVariableDependencies", "providesPerElementDependencies = false");
}
EXPORT fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                               const fmi3ValueReference knowns[], size_t nKnowns,
                                               const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                               size_t nSensitivity) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3GetDirectionalDerivative", "providesDirectionalDerivatives = false");
}
EXPORT fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                           const fmi3ValueReference knowns[], size_t nKnowns,
                                           const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                           size_t nSensitivity) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3GetAdjointDerivative", "providesAdjointDerivatives = false");
}
EXPORT fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                           const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    GUARD(c, fmi3Status);
    return unsupported(g, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder = 0");
}

/* -- Model Exchange (3.2: only in a Model Exchange instance) ------------------------------------ */
/* a Model Exchange instance (else said: co-simulation has no such function) */
static int me_instance(Guard *g, const char *fn) {
    if (G3(g)->me) return 1;
    unsupported(g, fn, "Model Exchange only; this is a co-simulation instance");
    return 0;
}

/* an array of the FMU's continuous states (or event indicators): n as it has, a pointer if n > 0 */
static int me_array(Guard *g, const char *fn, const void *p, size_t n, size_t want, const char *what) {
    if (n != want) {
        glog(g, Error, "%s: %s = %zu, but this FMU has %zu", fn, what, n, want);
        return 0;
    }
    if (n && !p) { glog(g, Error, "%s: NULL array", fn); return 0; }
    return 1;
}

/* a get of n values from the model: never NaN with fmi3OK */
static fmi3Status me_got(Guard *g, const char *fn, fmi3Status s, const fmi3Float64 v[], size_t n) {
    s = got(g, s);
    if (s <= fmi3Warning)
        for (size_t i = 0; i < n; i++)
            if (isnan(v[i])) {
                glog(g, Error, "%s: item %zu is NaN%s%s", fn, i, g->reason[0] ? "; the model's last error: " : "",
                     g->reason);
                return fmi3Error;
            }
    return s;
}

EXPORT fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) {
    GUARD(c, fmi3Status);
    if (!me_instance(g, __func__) || !allowed(g, S_EVENT, __func__)) return fmi3Error;
    g->state = S_CONT;                  /* pythonfmu3's does nothing */
    return fmi3OK;
}
EXPORT fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                              fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    GUARD(c, fmi3Status);
    if (!me_instance(g, __func__) || !allowed(g, S_CONT, __func__)) return fmi3Error;
    if (!enterEventMode || !terminateSimulation) {
        glog(g, Error, "%s: NULL out-argument (enterEventMode and terminateSimulation must point to variables)",
             __func__);
        return fmi3Error;
    }
    *enterEventMode = fmi3False;        /* no step events, never the end (needsCompletedIntegratorStep = false) */
    *terminateSimulation = fmi3False;
    return fmi3OK;
}
EXPORT fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 time) {
    GUARD(c, fmi3Status);
    if (!me_instance(g, __func__) || !allowed(g, S_EVENT | S_CONT, __func__)) return fmi3Error;
    if (!isfinite(time)) { glog(g, Error, "%s: time %g: need a finite time", __func__, time); return fmi3Error; }
    return settle(g, F.SetTime(g->inner, time));
}
EXPORT fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 continuousStates[],
                                          size_t nContinuousStates) {
    GUARD(c, fmi3Status);
    if (!me_instance(g, __func__) || !allowed(g, S_CONT, __func__)
        || !me_array(g, __func__, continuousStates, nContinuousStates, g->t.n_states, "nContinuousStates"))
        return fmi3Error;
    for (size_t i = 0; i < nContinuousStates; i++)
        if (!isfinite(continuousStates[i])) {
            glog(g, Error, "%s: state %zu is %g: need finite states", __func__, i, continuousStates[i]);
            return fmi3Error;
        }
    return settle(g, F.SetContinuousStates(g->inner, continuousStates, nContinuousStates));
}

/* the gets of the continuous states' values, derivatives and nominals */
#define ME_GETTER(NAME, INNER) \
EXPORT fmi3Status fmi3Get##NAME(fmi3Instance c, fmi3Float64 values[], size_t nContinuousStates) { \
    GUARD(c, fmi3Status); \
    if (!me_instance(g, __func__) || !allowed(g, M_ME_GET, __func__) \
        || !me_array(g, __func__, values, nContinuousStates, g->t.n_states, "nContinuousStates")) \
        return fmi3Error; \
    return me_got(g, __func__, INNER, values, nContinuousStates); \
}
ME_GETTER(ContinuousStates, F.GetContinuousStates(g->inner, values, nContinuousStates))
ME_GETTER(ContinuousStateDerivatives, F.GetContinuousStateDerivatives(g->inner, values, nContinuousStates))
ME_GETTER(NominalsOfContinuousStates, F.GetNominalsOfContinuousStates(g->inner, values, nContinuousStates))

EXPORT fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    GUARD(c, fmi3Status);
    if (!me_instance(g, __func__) || !allowed(g, M_ME_GET, __func__)
        || !me_array(g, __func__, eventIndicators, nEventIndicators, g->t.n_indicators, "nEventIndicators"))
        return fmi3Error;
    return fmi3OK;                      /* none (no <EventIndicator>): nothing to ask the model */
}
/* the counts, from the rules table (the build writes what modelDescription.xml declares) */
EXPORT fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *nEventIndicators) {
    GUARD(c, fmi3Status);
    if (!me_instance(g, __func__) || !allowed(g, M_ME, __func__)) return fmi3Error;
    if (!nEventIndicators) { glog(g, Error, "%s: NULL nEventIndicators", __func__); return fmi3Error; }
    *nEventIndicators = g->t.n_indicators;
    return fmi3OK;
}
EXPORT fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *nContinuousStates) {
    GUARD(c, fmi3Status);
    if (!me_instance(g, __func__) || !allowed(g, M_ME, __func__)) return fmi3Error;
    if (!nContinuousStates) { glog(g, Error, "%s: NULL nContinuousStates", __func__); return fmi3Error; }
    *nContinuousStates = g->t.n_states;
    return fmi3OK;
}

/* -- FMU states: the core's ------------------------------------------------------------------ */
EXPORT fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *state) {
    GUARD(c, fmi3Status);
    return guard_get_state(g, __func__, state);
}
EXPORT fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState state) {
    GUARD(c, fmi3Status);
    return guard_set_state(g, __func__, state);
}
EXPORT fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *state) {
    GUARD(c, fmi3Status);
    return guard_free_state(g, __func__, state);
}
EXPORT fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState state, size_t *size) {
    GUARD(c, fmi3Status);
    return guard_state_size(g, __func__, state, size);
}
EXPORT fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState state, fmi3Byte bytes[], size_t size) {
    GUARD(c, fmi3Status);
    return guard_serialize(g, __func__, state, bytes, size);
}
EXPORT fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte bytes[], size_t size, fmi3FMUState *state) {
    GUARD(c, fmi3Status);
    return guard_deserialize(g, __func__, bytes, size, state);
}

/* -- the step ---------------------------------------------------------------------------------- */
EXPORT fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                             fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                             fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                             fmi3Float64 *lastSuccessfulTime) {
    GUARD(c, fmi3Status);
    if (G3(g)->me) return unsupported(g, "fmi3DoStep", "co-simulation only; this is a Model Exchange instance");
    if (!allowed(g, S_STEP, "fmi3DoStep")) return fmi3Error;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime) {
        glog(g, Error, "fmi3DoStep: NULL out-argument (eventHandlingNeeded, terminateSimulation, earlyReturn and "
             "lastSuccessfulTime must point to variables)");
        return fmi3Error;
    }
    double t = currentCommunicationPoint, h = communicationStepSize;
    if (!isfinite(t) || !isfinite(h) || !(h > 0)) {
        glog(g, Error, "fmi3DoStep: currentCommunicationPoint %g, communicationStepSize %g: need finite values "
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
