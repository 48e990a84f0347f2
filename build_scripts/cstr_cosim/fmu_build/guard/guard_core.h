/* guard_core.h: the interface of the guard's core (guard_core.c) to its per-version entry points
 * (fmi_guard.c for FMI 2.0, fmi3_guard.c for FMI 3.0), in the shape of Reference-FMUs (model.h
 * and cosimulation.c hold the model once, fmi2Functions.c/fmi3Functions.c translate the
 * standard's signatures to it).
 *
 * The core holds, once, everything that does not depend on the FMI version:
 *  - the instance (Guard below: its state machine state, the worst status the model logged in
 *    the current call, why it is in error, its rules table) and its life: the checks of an
 *    instantiation, the call of the inner one, the free;
 *  - the state machine's common checks (allowed, settle, got, orphaned) and the checks of a get
 *    or set against the rules table (check_vars, check_range);
 *  - the guard's own messages (glog) and what the model logs (guard_heard);
 *  - the FMU-state functions (get, set, free, size, serialize, deserialize), the registry of live
 *    states and the envelope of a serialized state (magic, GUID, length, CRC-32, the state
 *    machine state it was taken in);
 *  - the inner library (pythonfmu's or pythonfmu3's binary beside the guard) and the Python
 *    runtime (a libpython where the host has none, one thread state per host thread, sys.path and
 *    sys.modules, the inner interpreter state's end).
 * A version's file describes itself in a Version (its function names' prefix, its state names,
 * how a message goes to the host, the inner library's symbols and FMU-state functions) and
 * defines the exported FMI functions. Each guard library is guard_core.c and one version's file,
 * compiled together (build_guard.sh): every library has its own copy of the core's statics.
 */
#ifndef GUARD_CORE_H
#define GUARD_CORE_H

#include <stddef.h>

#define EXPORT __attribute__((visibility("default")))

/* the tag of a live instance and of a live FMU state of the guard (0 once freed) */
#define GUARD_MAGIC 0x5eed3u

/* the status codes: FMI 2.0's and FMI 3.0's have these numbers (a version casts) */
typedef enum { OK = 0, Warning = 1, Discard = 2, Error = 3, Fatal = 4 } Status;

/* the state machine states, one bit each (a set of them is a mask); FMI 3.0 has no stepFailed,
 * FMI 3.0 Model Exchange has Event Mode and Continuous-Time Mode where co-simulation has Step Mode */
enum {
    S_INSTANTIATED = 1, S_INIT = 2, S_STEP = 4, S_FAILED = 8, S_TERMINATED = 16, S_ERROR = 32, S_FATAL = 64,
    S_EVENT = 128, S_CONT = 256
};
#define N_STATES 9
#define S_RUNNING (S_STEP | S_FAILED | S_EVENT | S_CONT)   /* after initialization, before termination */

/* -- the variables (resources/fmi_guard.txt) ---------------------------------------------- */
typedef struct {
    unsigned vr;
    char type;          /* FMI 2.0: R I B S E; FMI 3.0: F I L U B S E (the build's letter) */
    unsigned rule_before, rule_step;   /* the rule refusing a set before / in step mode (0: none) */
    int has_min, has_max;
    double min, max;
    char name[128];
} Var;

typedef struct {
    char guid[64];                      /* the GUID (FMI 2.0) or instantiationToken (FMI 3.0) */
    char resdir[4096];                  /* the resources folder, a decoded path */
    char libpython[1024];               /* the libpython the FMU was built with ("" if unknown) */
    char slave[128];                    /* the slave module (resources/slavemodule.txt; "" if none) */
    Var *vars;
    size_t nvars;
    char rules[8][128];                 /* the rules' texts (r N TEXT), written by the build */
    int me;                             /* the FMU offers Model Exchange (me N_STATES N_INDICATORS) */
    size_t n_states, n_indicators;      /* its continuous states and event indicators */
} RuleTable;

const Var *find_var(const RuleTable *t, unsigned vr);

/* -- a version ------------------------------------------------------------------------------ */
typedef struct Guard Guard;

typedef struct { const char *name; void **slot; } Sym;   /* an inner function and where it goes */

typedef struct {
    const char *prefix;                 /* of the functions' names: "fmi2", "fmi3" */
    const char *inner_name;             /* the inner library, in messages: "pythonfmu" */
    const char *token_word;             /* what the instantiation's token is called: "GUID" */
    int uri;                            /* the resources location is a URI (FMI 2.0), else a path */
    char ser_magic[9];                  /* the first 8 bytes of a serialized state */
    int settable;                       /* the states in which FMU states may be taken and set (the
                                         * instance's modes narrow it to those of its interface) */
    char enum_as;                       /* the type letter of the functions Enumerations go through */
    const char *state_names[N_STATES];  /* by bit: S_INSTANTIATED first */
    const char *(*type_name)(char type);
    void (*say)(Guard *g, Status status, const char *msg);   /* the guard's own message to the host */
    void (*free_own)(Guard *g);         /* before the instance's memory is freed; may be NULL */
    const Sym *syms;                    /* the inner library's functions, all required */
    size_t nsyms;
    /* the inner library's instance and FMU-state functions, in the core's types */
    void (*free_instance)(void *inner);
    Status (*get_state)(void *inner, void **state);
    Status (*set_state)(void *inner, void *state);
    Status (*free_state)(void *inner, void **state);
    Status (*state_size)(void *inner, void *state, size_t *size);
    Status (*serialize)(void *inner, void *state, unsigned char *bytes, size_t size);
    Status (*deserialize)(void *inner, const unsigned char *bytes, size_t size, void **state);
} Version;

/* -- an instance: a version's own instance struct starts with it ---------------------------- */
struct Guard {
    unsigned live;                      /* GUARD_MAGIC while the instance lives */
    const Version *v;
    void *inner;                        /* the inner library's instance */
    int state;
    int modes;                          /* the states its interface has (guard_new: v->settable) */
    int worst;                          /* worst status logged by the model during this call */
    char name[256];
    char reason[512];                   /* why the instance is in error or fatal */
    unsigned generation;                /* of the Python interpreter it was made in */
    RuleTable t;                        /* GUID, resources folder, variables, rules */
};

/* A new instance of `size` bytes (a version's struct) with the name, its modes the version's
 * settable states (a version narrows them to its interface's before guard_instantiate; with
 * S_CONT in them the FMU must offer Model Exchange); NULL if out of memory. */
Guard *guard_new(size_t size, const Version *v, const char *name);
/* The rules table of the resources, the token checked, the runtime and the inner library ready,
 * then make(g, uri, ctx) makes the inner instance (state_first: the inner library makes its
 * interpreter state before the model, so even a failed instantiation leaves one). g, in state
 * Instantiated, or NULL: said, and g freed. */
Guard *guard_instantiate(Guard *g, const char *fn, const char *resources, const char *token, int state_first,
                         void *(*make)(Guard *g, const char *uri, void *ctx), void *ctx);
void guard_discard(Guard *g);           /* an instance that never had an inner one */
void guard_free(Guard *g, const char *fn);

/* every FMI function's start: a live instance of this library (else NULL, *status Error), the
 * interpreter still there (else NULL, *status the answer: orphaned), this thread's Python thread
 * state, this build's modules in sys.modules */
Guard *guard_enter(void *c, const char *fn, Status *status);
#define GUARD(c, STATUS_TYPE) Status enter_; Guard *g = guard_enter((c), __func__, &enter_); \
    if (!g) return (STATUS_TYPE)enter_

/* -- messages ----------------------------------------------------------------------------------- */
int logger_usable(const void *fn);      /* the host's logger may be called now */
void glog(Guard *g, Status status, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
void guard_heard(Guard *g, Status status, const char *message);   /* the model logged this */

/* -- the state machine -------------------------------------------------------------------------- */
const char *state_name(const Guard *g, int state);
int allowed(Guard *g, int mask, const char *fn);
Status settle(Guard *g, Status s);      /* a call that reached the model */
Status moved(Guard *g, Status s, int to);   /* a call that reached the model, in state `to` if it succeeded */
Status got(Guard *g, Status s);         /* a get that reached the model */

/* -- the variables: known, of the function's type, settable now (setting), in range ------------ */
int check_vars(Guard *g, const char *fn, const unsigned vr[], size_t n, char type, int setting);
/* kind: 'd' double, 'i' int32_t, 'l' int64_t, 'u' uint64_t values */
int check_range(Guard *g, const char *fn, const unsigned vr[], size_t n, const void *values, char kind);

/* -- FMU states ------------------------------------------------------------------------------- */
Status guard_get_state(Guard *g, const char *fn, void **state);
Status guard_set_state(Guard *g, const char *fn, void *state);
Status guard_free_state(Guard *g, const char *fn, void **state);
Status guard_state_size(Guard *g, const char *fn, void *state, size_t *size);
Status guard_serialize(Guard *g, const char *fn, void *state, unsigned char *bytes, size_t size);
Status guard_deserialize(Guard *g, const char *fn, const unsigned char *bytes, size_t size, void **state);

#endif /* GUARD_CORE_H */
