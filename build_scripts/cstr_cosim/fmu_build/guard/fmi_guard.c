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
 *  - the Python runtime (guard_core.c, shared with the FMI 3.0 guard): in a host without
 *    libpython (a C/C++ program) the guard loads one itself, RTLD_GLOBAL, and gives the interpreter that library's home; each
 *    host thread gets one Python thread state, kept (pythonfmu would make and free one per
 *    call); the last fmi2FreeInstance takes this FMU's resources folder off sys.path and its
 *    modules out of sys.modules; pythonfmu's interpreter state is finalized before pythonfmu's
 *    own exit-time destructors run (at exit or when this library is unloaded), so no host needs
 *    to call finalizePythonInterpreter() (still exported and forwarded, for hosts that do).
 *
 * This file is the FMI 2.0 entry points only: each translates its call to the guard's core
 * (guard_core.h, guard_core.c: the instance, the state machine's checks, the messages, the FMU
 * states, the Python runtime), which it is compiled together with (build_guard.sh).
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "guard_core.h"

/* The FMI 2.0.1 types and function prototypes from the standard's own headers (fmi2/, 2-clause
 * BSD, Modelica Association; the copies fmpy ships): the functions defined below must match
 * their prototypes there, and the inner library's functions are reached through the
 * standard's function types. */
#include "fmi2Functions.h"

_Static_assert((int)fmi2OK == OK && (int)fmi2Warning == Warning && (int)fmi2Discard == Discard
               && (int)fmi2Error == Error && (int)fmi2Fatal == Fatal, "the core's status codes are FMI 2.0's");

/* -- the states of FMI 2.0 co-simulation (guard_core.h) in which each function is allowed ------ */
#define M_ALL (S_INSTANTIATED | S_INIT | S_STEP | S_FAILED | S_TERMINATED | S_ERROR)
#define M_GET (S_INIT | S_STEP | S_FAILED | S_TERMINATED | S_ERROR)
#define M_SET (S_INSTANTIATED | S_INIT | S_STEP)
#define M_STATUS (S_STEP | S_FAILED | S_TERMINATED)

/* -- the inner library (pythonfmu) -------------------------------------------------------- */
static struct {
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
} F;

#define SYM(field) {"fmi2" #field, (void **)&F.field}
static const Sym SYMS[] = {
    SYM(Instantiate), SYM(FreeInstance), SYM(SetDebugLogging), SYM(SetupExperiment),
    SYM(EnterInitializationMode), SYM(ExitInitializationMode), SYM(Terminate), SYM(Reset),
    SYM(GetReal), SYM(GetInteger), SYM(GetBoolean), SYM(GetString),
    SYM(SetReal), SYM(SetInteger), SYM(SetBoolean), SYM(SetString),
    SYM(GetFMUstate), SYM(SetFMUstate), SYM(FreeFMUstate), SYM(SerializedFMUstateSize),
    SYM(SerializeFMUstate), SYM(DeSerializeFMUstate), SYM(DoStep),
};
#undef SYM

/* the core's view of the inner FMU-state functions */
static void free_instance(void *inner) { F.FreeInstance(inner); }
static Status get_state(void *inner, void **state) { return F.GetFMUstate(inner, state); }
static Status set_state(void *inner, void *state) { return F.SetFMUstate(inner, state); }
static Status free_state(void *inner, void **state) { return F.FreeFMUstate(inner, state); }
static Status state_size(void *inner, void *state, size_t *size) { return F.SerializedFMUstateSize(inner, state, size); }
static Status serialize(void *inner, void *state, unsigned char *bytes, size_t size) {
    return F.SerializeFMUstate(inner, state, (fmi2Byte *)bytes, size);
}
static Status deserialize(void *inner, const unsigned char *bytes, size_t size, void **state) {
    return F.DeSerializeFMUstate(inner, (const fmi2Byte *)bytes, size, state);
}

/* -- an instance: the core's and FMI 2.0's own ------------------------------------------------ */
typedef struct {
    Guard core;                         /* first: the core's Guard * is this */
    fmi2CallbackFunctions host, mine;   /* the host's callbacks; the ones pythonfmu gets */
    double last_time;
} Guard2;
#define G2(g) ((Guard2 *)(g))

/* The message goes out as the format string with every '%' doubled and no arguments: a host
 * that formats it (as the standard says) and one that prints it as it is both show the text. */
static void forward(Guard *g, fmi2String name, fmi2Status status, fmi2String category, const char *msg) {
    const fmi2CallbackFunctions *host = &G2(g)->host;
    if (!logger_usable((const void *)host->logger)) return;   /* none, or Python's and Python gone */
    char out[2048];
    size_t k = 0;
    for (const char *p = msg ? msg : ""; *p && k + 2 < sizeof out; p++) {
        out[k++] = *p;
        if (*p == '%') out[k++] = '%';
    }
    out[k] = 0;
    host->logger(host->componentEnvironment, name, status, category, out);
}

static void say(Guard *g, Status status, const char *msg) {
    forward(g, g->name, status, status >= Error ? "logStatusError" : "logAll", msg);
}

static void guard_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                         fmi2String category, fmi2String message, ...) {
    Guard *g = env;
    if (!g) return;
    guard_heard(g, status, message);
    forward(g, name ? name : g->name, status, category, message);
}

static const char *type_name(char type) {
    return type == 'R' ? "Real" : type == 'I' ? "Integer" : type == 'E' ? "Enumeration"
         : type == 'B' ? "Boolean" : "String";
}

static const Version FMI2 = {
    .prefix = "fmi2", .inner_name = "pythonfmu", .token_word = "GUID", .uri = 1,
    .ser_magic = "CSTRFMU1", .settable = M_ALL, .enum_as = 'I',
    .state_names = {"instantiated", "initialization mode", "step mode (stepComplete)",
                    "stepFailed (after fmi2Discard)", "terminated", "error", "fatal"},
    .type_name = type_name, .say = say, .free_own = NULL,
    .syms = SYMS, .nsyms = sizeof SYMS / sizeof *SYMS,
    .free_instance = free_instance, .get_state = get_state, .set_state = set_state, .free_state = free_state,
    .state_size = state_size, .serialize = serialize, .deserialize = deserialize,
};

/* -- the FMI functions -------------------------------------------------------------------- */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

typedef struct { fmi2String name; fmi2Type type; fmi2String guid; fmi2Boolean visible, loggingOn; } Call;

static void *instantiate_inner(Guard *g, const char *uri, void *ctx) {
    const Call *a = ctx;
    Guard2 *x = G2(g);
    x->mine = x->host;
    x->mine.logger = guard_logger;
    x->mine.componentEnvironment = g;
    return F.Instantiate(a->name, a->type, a->guid, uri, &x->mine, a->visible, a->loggingOn);
}

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                                     const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                     fmi2Boolean loggingOn) {
    Guard *g = guard_new(sizeof(Guard2), &FMI2, name);
    if (!g) {
        if (functions && logger_usable((const void *)functions->logger))
            functions->logger(functions->componentEnvironment, name ? name : "instance", fmi2Error, "logStatusError",
                              "fmi2Instantiate: out of memory");
        return NULL;
    }
    if (functions) G2(g)->host = *functions;
    if (type != fmi2CoSimulation) {
        glog(g, Error, "fmi2Instantiate: only co-simulation (fmi2CoSimulation) is supported");
        guard_discard(g);
        return NULL;
    }
    Call call = {name, type, guid, visible, loggingOn};
    return guard_instantiate(g, __func__, resources, guid, 0, instantiate_inner, &call);
}

EXPORT void fmi2FreeInstance(fmi2Component c) { guard_free(c, __func__); }

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    GUARD(c, fmi2Status);
    if (!allowed(g, M_ALL, __func__)) return fmi2Error;
    return settle(g, F.SetDebugLogging(g->inner, on, n, cats));
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0,
                                      fmi2Boolean stopDef, fmi2Real t1) {
    GUARD(c, fmi2Status);
    if (!allowed(g, S_INSTANTIATED, __func__)) return fmi2Error;
    if (!isfinite(t0) || (stopDef && !(t1 >= t0)) || (tolDef && !(tol > 0 && tol < 1))) {
        glog(g, Error, "fmi2SetupExperiment: start %g, stop %g%s, tolerance %g%s: need a finite start, "
             "stop >= start, 0 < tolerance < 1", t0, t1, stopDef ? "" : " (undefined)", tol, tolDef ? "" : " (undefined)");
        return fmi2Error;
    }
    G2(g)->last_time = t0;
    return settle(g, F.SetupExperiment(g->inner, tolDef, tol, t0, stopDef, t1));
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    GUARD(c, fmi2Status);
    if (!allowed(g, S_INSTANTIATED, __func__)) return fmi2Error;
    return moved(g, F.EnterInitializationMode(g->inner), S_INIT);
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    GUARD(c, fmi2Status);
    if (!allowed(g, S_INIT, __func__)) return fmi2Error;
    return moved(g, F.ExitInitializationMode(g->inner), S_STEP);
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c) {
    GUARD(c, fmi2Status);
    if (!allowed(g, S_STEP | S_FAILED, __func__)) return fmi2Error;
    return moved(g, F.Terminate(g->inner), S_TERMINATED);
}

EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    GUARD(c, fmi2Status);
    if (!allowed(g, M_ALL, __func__)) return fmi2Error;
    return moved(g, F.Reset(g->inner), S_INSTANTIATED);
}

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    GUARD(c, fmi2Status);
    if (!allowed(g, M_GET, __func__) || !check_vars(g, __func__, vr, n, 'R', 0)) return fmi2Error;
    fmi2Status s = F.GetReal(g->inner, vr, n, v);
    if (s == fmi2OK)
        for (size_t i = 0; i < n; i++)
            if (isnan(v[i])) {
                glog(g, Error, "fmi2GetReal: %s is NaN%s%s", find_var(&g->t, vr[i])->name,
                     g->reason[0] ? "; the model's last error: " : "", g->reason);
                return fmi2Error;
            }
    return got(g, s);
}

#define GETTER(NAME, T, CODE) \
EXPORT fmi2Status fmi2Get##NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n, T v[]) { \
    GUARD(c, fmi2Status); \
    if (!allowed(g, M_GET, __func__) || !check_vars(g, __func__, vr, n, CODE, 0)) return fmi2Error; \
    return got(g, F.Get##NAME(g->inner, vr, n, v)); \
}
GETTER(Integer, fmi2Integer, 'I')
GETTER(Boolean, fmi2Boolean, 'B')
GETTER(String, fmi2String, 'S')

/* RANGE: the kind of value check_range compares (0: none) */
#define SETTER(NAME, T, CODE, RANGE) \
EXPORT fmi2Status fmi2Set##NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n, const T v[]) { \
    GUARD(c, fmi2Status); \
    if (!allowed(g, M_SET, __func__) || !check_vars(g, __func__, vr, n, CODE, 1)) return fmi2Error; \
    if (RANGE && !check_range(g, __func__, vr, n, v, RANGE)) return fmi2Error; \
    return settle(g, F.Set##NAME(g->inner, vr, n, v)); \
}
SETTER(Real, fmi2Real, 'R', 'd')
SETTER(Integer, fmi2Integer, 'I', 'i')
SETTER(Boolean, fmi2Boolean, 'B', 0)

EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    GUARD(c, fmi2Status);
    if (!allowed(g, M_SET, __func__) || !check_vars(g, __func__, vr, n, 'S', 1)) return fmi2Error;
    for (size_t i = 0; i < n; i++)
        if (!v || !v[i]) { glog(g, Error, "fmi2SetString: NULL string for value reference %u", vr[i]); return fmi2Error; }
    return settle(g, F.SetString(g->inner, vr, n, v));
}

/* -- FMU states: the core's ------------------------------------------------------------------ */
EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    GUARD(c, fmi2Status);
    return guard_get_state(g, __func__, state);
}
EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    GUARD(c, fmi2Status);
    return guard_set_state(g, __func__, state);
}
EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    GUARD(c, fmi2Status);
    return guard_free_state(g, __func__, state);
}
EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    GUARD(c, fmi2Status);
    return guard_state_size(g, __func__, state, size);
}
EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    GUARD(c, fmi2Status);
    return guard_serialize(g, __func__, state, (unsigned char *)bytes, size);
}
EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    GUARD(c, fmi2Status);
    return guard_deserialize(g, __func__, (const unsigned char *)bytes, size, state);
}

EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                               const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]) {
    GUARD(c, fmi2Status);
    glog(g, Error, "fmi2GetDirectionalDerivative is not supported (providesDirectionalDerivative=false)");
    return fmi2Error;
}
EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                              const fmi2Integer order[], const fmi2Real v[]) {
    GUARD(c, fmi2Status);
    glog(g, Error, "fmi2SetRealInputDerivatives is not supported (canInterpolateInputs=false)");
    return fmi2Error;
}
EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                               const fmi2Integer order[], fmi2Real v[]) {
    GUARD(c, fmi2Status);
    glog(g, Error, "fmi2GetRealOutputDerivatives is not supported (maxOutputDerivativeOrder=0)");
    return fmi2Error;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    GUARD(c, fmi2Status);
    if (!allowed(g, S_STEP, __func__)) return fmi2Error;
    fmi2Status s = F.DoStep(g->inner, t, h, noSetPrior);
    if (s == fmi2OK && g->worst >= Error) s = fmi2Discard;
    if (s <= fmi2Warning) { G2(g)->last_time = t + h; return s; }
    if (s == fmi2Discard) { G2(g)->last_time = t; g->state = S_FAILED; return s; }
    return settle(g, s);
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c) {
    GUARD(c, fmi2Status);
    glog(g, Error, "fmi2CancelStep is not allowed in state %s (fmi2DoStep never returns fmi2Pending)",
         state_name(g, g->state));
    return fmi2Error;
}

EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) {
    GUARD(c, fmi2Status);
    if (!allowed(g, M_STATUS, __func__)) return fmi2Error;
    glog(g, Warning, "fmi2GetStatus: no asynchronous steps (fmi2DoStep never returns fmi2Pending)");
    return fmi2Discard;
}
EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    GUARD(c, fmi2Status);
    if (!allowed(g, M_STATUS, __func__)) return fmi2Error;
    if (k != fmi2LastSuccessfulTime || !v) return fmi2Discard;
    *v = G2(g)->last_time;
    return fmi2OK;
}
EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) {
    GUARD(c, fmi2Status);
    if (!allowed(g, M_STATUS, __func__)) return fmi2Error;
    return fmi2Discard;
}
EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    GUARD(c, fmi2Status);
    if (!allowed(g, M_STATUS, __func__)) return fmi2Error;
    if (k != fmi2Terminated || !v) return fmi2Discard;
    *v = 0;                       /* these models never end the simulation themselves */
    return fmi2OK;
}
EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) {
    GUARD(c, fmi2Status);
    if (!allowed(g, M_STATUS, __func__)) return fmi2Error;
    return fmi2Discard;
}
