/* FMI 2.0 loader of the DP FMUs: the FMU's binaries/linux64/<modelIdentifier>.so.
 *
 * A pythonfmu binary does not link libpython: it needs the Python C API in the process already
 * (true in Python hosts, nowhere else) and an interpreter that can import numpy. This loader makes
 * the FMU self-sufficient on the machine that built it. On the first fmi2Instantiate it
 *
 *   1. finds out whether the process has Python (Py_IsInitialized in the global scope: a Python
 *      host such as FMPy, libcosimpy or ecospy). If not, it dlopens the libpython the FMU was
 *      built with, RTLD_GLOBAL, so that pythonfmu's binary resolves its symbols against it;
 *   2. if no interpreter is running yet (a C/C++ host: the FMI Compliance Checker, the ecos and
 *      cosim CLIs, OMSimulator), starts it itself, *before* pythonfmu does, with the build's
 *      Python home and its site-packages (where numpy is) put first on sys.path (through
 *      site.addsitedir, so .pth files count), then releases the GIL. pythonfmu 0.7.0 starts the
 *      interpreter in fmi2Instantiate (its PyState is created by the first instantiation, not when
 *      its library is loaded) and leaves an interpreter that is already running alone, so this
 *      set-up is the one in force. A Python host's interpreter and sys.path are never touched;
 *   3. dlopens pythonfmu's own binary (binaries/linux64/pythonfmu/<modelIdentifier>.so, next to
 *      this file, carrying the exit fix of orchestration/pythonfmu_patch.py) RTLD_LOCAL, and from
 *      then on forwards every fmi2 call to it unchanged.
 *
 * Where Python is, in order (the first that sets a value wins, per value):
 *   - the environment: DPCOSIM_LIBPYTHON (the shared libpython), DPCOSIM_PYTHONHOME (its prefix),
 *     DPCOSIM_PYTHONPATH (':'-separated folders put first on sys.path, e.g. a venv's site-packages);
 *   - the file named by DPCOSIM_PYTHON_CONFIG, else $XDG_CONFIG_HOME/dpcosim/fmu-python.conf, else
 *     $HOME/.config/dpcosim/fmu-python.conf: lines "libpython = ...", "pythonhome = ...",
 *     "pythonpath = ..." ('#' starts a comment);
 *   - what orchestration/build.py recorded when it compiled this file (-D DP_LIBPYTHON=... etc.).
 * A failure is reported through the host's logger (and on stderr) and fmi2Instantiate returns NULL.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <wchar.h>

#include "fmi2Functions.h"

#ifndef DP_LIBPYTHON
#define DP_LIBPYTHON ""
#endif
#ifndef DP_PYTHONHOME
#define DP_PYTHONHOME ""
#endif
#ifndef DP_PYTHONPATH
#define DP_PYTHONPATH ""
#endif
#ifndef DP_UNDERLYING
#error "DP_UNDERLYING (pythonfmu's binary, relative to this library's folder) must be defined"
#endif

/* Marker: orchestration/pythonfmu_patch.py recognises the loader by it (and leaves it alone). */
__attribute__((used)) const char dpcosim_fmi2_loader[] = "DPCOSIM_FMI2_LOADER 1";

#define PATH_CHARS 4096
static char libpython[PATH_CHARS], pythonhome[PATH_CHARS], pythonpath[4 * PATH_CHARS];
static char error[2 * PATH_CHARS];
static void *underlying;
static pthread_once_t once = PTHREAD_ONCE_INIT;

/* ---- the forwarded functions ------------------------------------------------------------------ */
#define FMI2_FUNCTIONS(X) \
    X(fmi2SetDebugLogging) X(fmi2Instantiate) X(fmi2FreeInstance) X(fmi2SetupExperiment) \
    X(fmi2EnterInitializationMode) X(fmi2ExitInitializationMode) X(fmi2Terminate) X(fmi2Reset) \
    X(fmi2GetReal) X(fmi2GetInteger) X(fmi2GetBoolean) X(fmi2GetString) \
    X(fmi2SetReal) X(fmi2SetInteger) X(fmi2SetBoolean) X(fmi2SetString) \
    X(fmi2GetFMUstate) X(fmi2SetFMUstate) X(fmi2FreeFMUstate) X(fmi2SerializedFMUstateSize) \
    X(fmi2SerializeFMUstate) X(fmi2DeSerializeFMUstate) X(fmi2GetDirectionalDerivative) \
    X(fmi2EnterEventMode) X(fmi2NewDiscreteStates) X(fmi2EnterContinuousTimeMode) \
    X(fmi2CompletedIntegratorStep) X(fmi2SetTime) X(fmi2SetContinuousStates) X(fmi2GetDerivatives) \
    X(fmi2GetEventIndicators) X(fmi2GetContinuousStates) X(fmi2GetNominalsOfContinuousStates) \
    X(fmi2SetRealInputDerivatives) X(fmi2GetRealOutputDerivatives) X(fmi2DoStep) X(fmi2CancelStep) \
    X(fmi2GetStatus) X(fmi2GetRealStatus) X(fmi2GetIntegerStatus) X(fmi2GetBooleanStatus) \
    X(fmi2GetStringStatus)

#define POINTER(name) static name##TYPE *p_##name;
FMI2_FUNCTIONS(POINTER)

/* ---- configuration ---------------------------------------------------------------------------- */
static void copy(char *dst, size_t n, const char *src) {
    snprintf(dst, n, "%s", src ? src : "");
}

static char *trim(char *s) {
    while (*s == ' ' || *s == '\t') s++;
    char *e = s + strlen(s);
    while (e > s && (e[-1] == ' ' || e[-1] == '\t' || e[-1] == '\n' || e[-1] == '\r')) *--e = '\0';
    return s;
}

/* Read "key = value" lines of the configuration file into the values not set yet (set[]). */
static void read_config(int set[3]) {
    char file[PATH_CHARS] = "";
    const char *named = getenv("DPCOSIM_PYTHON_CONFIG"), *xdg = getenv("XDG_CONFIG_HOME"), *home = getenv("HOME");
    if (named && *named) copy(file, sizeof file, named);
    else if (xdg && *xdg) snprintf(file, sizeof file, "%s/dpcosim/fmu-python.conf", xdg);
    else if (home && *home) snprintf(file, sizeof file, "%s/.config/dpcosim/fmu-python.conf", home);
    FILE *f = *file ? fopen(file, "r") : NULL;
    if (!f) return;
    char line[4 * PATH_CHARS];
    while (fgets(line, sizeof line, f)) {
        char *hash = strchr(line, '#');
        if (hash) *hash = '\0';
        char *eq = strchr(line, '=');
        if (!eq) continue;
        *eq = '\0';
        char *key = trim(line), *value = trim(eq + 1);
        if (!set[0] && !strcmp(key, "libpython")) { copy(libpython, sizeof libpython, value); set[0] = 1; }
        if (!set[1] && !strcmp(key, "pythonhome")) { copy(pythonhome, sizeof pythonhome, value); set[1] = 1; }
        if (!set[2] && !strcmp(key, "pythonpath")) { copy(pythonpath, sizeof pythonpath, value); set[2] = 1; }
    }
    fclose(f);
}

static void configure(void) {
    int set[3] = {0, 0, 0};
    const char *v;
    if ((v = getenv("DPCOSIM_LIBPYTHON")) && *v) { copy(libpython, sizeof libpython, v); set[0] = 1; }
    if ((v = getenv("DPCOSIM_PYTHONHOME")) && *v) { copy(pythonhome, sizeof pythonhome, v); set[1] = 1; }
    if ((v = getenv("DPCOSIM_PYTHONPATH")) && *v) { copy(pythonpath, sizeof pythonpath, v); set[2] = 1; }
    read_config(set);
    if (!set[0]) copy(libpython, sizeof libpython, DP_LIBPYTHON);
    if (!set[1]) copy(pythonhome, sizeof pythonhome, DP_PYTHONHOME);
    if (!set[2]) copy(pythonpath, sizeof pythonpath, DP_PYTHONPATH);
}

/* ---- starting Python -------------------------------------------------------------------------- */
/* The few C-API functions used, resolved at run time (no Python.h needed to build the loader). */
typedef int IntVoid(void);
typedef void VoidInt(int);
typedef int IntStr(const char *);
typedef void *PtrVoid(void);
typedef wchar_t *DecodeLocale(const char *, size_t *);
typedef void SetHome(const wchar_t *);

/* Append s to the Python source in out as a single-quoted literal. */
static void append_literal(char *out, size_t n, const char *s, size_t len) {
    size_t k = strlen(out);
    if (k + 1 < n) out[k++] = '\'';
    for (size_t i = 0; i < len && k + 3 < n; i++) {
        if (s[i] == '\\' || s[i] == '\'') out[k++] = '\\';
        out[k++] = s[i];
    }
    if (k + 2 < n) { out[k++] = '\''; out[k++] = ','; }
    out[k] = '\0';
}

static int start_python(void) {
    IntVoid *is_initialized = (IntVoid *)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (!is_initialized) {  /* no Python in the process: bring the build's libpython, globally */
        if (!*libpython) {
            snprintf(error, sizeof error, "no libpython in the process and none recorded; set "
                     "DPCOSIM_LIBPYTHON or 'libpython =' in ~/.config/dpcosim/fmu-python.conf");
            return -1;
        }
        if (!dlopen(libpython, RTLD_NOW | RTLD_GLOBAL)) {
            snprintf(error, sizeof error, "cannot load libpython %s: %s (set DPCOSIM_LIBPYTHON or "
                     "'libpython =' in ~/.config/dpcosim/fmu-python.conf)", libpython, dlerror());
            return -1;
        }
        is_initialized = (IntVoid *)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
        if (!is_initialized) {
            snprintf(error, sizeof error, "%s has no Py_IsInitialized: not a libpython", libpython);
            return -1;
        }
    }
    if (is_initialized()) return 0;  /* a Python host, or an interpreter already started: leave it */

    VoidInt *initialize = (VoidInt *)dlsym(RTLD_DEFAULT, "Py_InitializeEx");
    IntStr *run = (IntStr *)dlsym(RTLD_DEFAULT, "PyRun_SimpleString");
    PtrVoid *save_thread = (PtrVoid *)dlsym(RTLD_DEFAULT, "PyEval_SaveThread");
    DecodeLocale *decode = (DecodeLocale *)dlsym(RTLD_DEFAULT, "Py_DecodeLocale");
    SetHome *set_home = (SetHome *)dlsym(RTLD_DEFAULT, "Py_SetPythonHome");
    if (!initialize || !run || !save_thread) {
        snprintf(error, sizeof error, "the Python in the process lacks Py_InitializeEx / PyRun_SimpleString");
        return -1;
    }
    if (*pythonhome && set_home && decode) {
        /* the prefix of the build's Python (its standard library), whatever the host executable */
        wchar_t *home = decode(pythonhome, NULL);  /* kept: Python keeps the pointer */
        if (home) set_home(home);
    }
    initialize(0);  /* 0: leave the host's signal handlers alone */
    static char code[8 * PATH_CHARS];
    snprintf(code, sizeof code, "import sys, site\n_dp_before = list(sys.path)\nfor _dp in (");
    for (const char *p = pythonpath; *p;) {
        const char *colon = strchr(p, ':');
        size_t len = colon ? (size_t)(colon - p) : strlen(p);
        if (len) append_literal(code, sizeof code, p, len);
        p += len + (colon != NULL);
    }
    strncat(code, "):\n    site.addsitedir(_dp)\n"
                  "sys.path[:] = [_dp for _dp in sys.path if _dp not in _dp_before] + _dp_before\n"
                  "del _dp_before\n", sizeof code - strlen(code) - 1);
    int failed = run(code);
    save_thread();  /* release the GIL: pythonfmu takes it with PyGILState_Ensure per call */
    if (failed) {
        snprintf(error, sizeof error, "could not put %.4000s on sys.path", pythonpath);
        return -1;
    }
    return 0;
}

static void load(void) {
    configure();
    if (start_python()) return;
    Dl_info me;
    char path[PATH_CHARS];
    if (!dladdr((void *)&fmi2Instantiate, &me) || !me.dli_fname) {
        snprintf(error, sizeof error, "cannot find the loader's own file");
        return;
    }
    copy(path, sizeof path, me.dli_fname);
    char *slash = strrchr(path, '/');
    if (slash) slash[1] = '\0';
    else path[0] = '\0';
    strncat(path, DP_UNDERLYING, sizeof path - strlen(path) - 1);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        snprintf(error, sizeof error, "cannot load pythonfmu's binary %s: %s", path, dlerror());
        return;
    }
#define RESOLVE(name) p_##name = (name##TYPE *)dlsym(lib, #name);
    FMI2_FUNCTIONS(RESOLVE)
    if (!p_fmi2Instantiate) {
        snprintf(error, sizeof error, "%s has no fmi2Instantiate", path);
        return;
    }
    underlying = lib;
}

/* ---- the log relay ---------------------------------------------------------------------------
 * pythonfmu 0.7.0 passes a message to the host's logger only while debug logging is on
 * (loggingOn / fmi2SetDebugLogging): with loggingOn = fmi2False, as libcosim's and ecos's FMI
 * layers instantiate, an FMU's error ("doStep failed at t = ...: ...", "refused non-finite value
 * nan for tau_x") never reached the host. FMI 2.0 (section 2.1.5) has the logger called when an
 * error occurs whatever loggingOn says, and loggingOn switch *debug* logging. So pythonfmu is
 * instantiated with logging on, through this relay, which passes to the host's logger every
 * message of status warning or worse, and the others only as the host asked (loggingOn, then
 * fmi2SetDebugLogging with its categories). The message goes on as pythonfmu passes it (a format
 * without arguments; fmu_base escapes '%'). */
struct relay {
    fmi2CallbackFunctions host, mine;  /* the host's callbacks; those pythonfmu gets (logger = relay) */
    fmi2Component component;
    fmi2Boolean on;                    /* the host's debug logging */
    char **categories;                 /* the host's categories (none: all) */
    size_t n_categories;
    struct relay *next;
};
static struct relay *relays;
static pthread_mutex_t relays_lock = PTHREAD_MUTEX_INITIALIZER;

static struct relay *find_relay(fmi2Component c) {
    pthread_mutex_lock(&relays_lock);
    struct relay *r = relays;
    while (r && r->component != c) r = r->next;
    pthread_mutex_unlock(&relays_lock);
    return r;
}

static void free_categories(struct relay *r) {
    for (size_t i = 0; i < r->n_categories; i++) free(r->categories[i]);
    free(r->categories);
    r->categories = NULL;
    r->n_categories = 0;
}

static void relay_logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                         fmi2String category, fmi2String message, ...) {
    struct relay *r = env;
    if (!r || !r->host.logger) return;
    int pass = status >= fmi2Warning && status <= fmi2Fatal;
    if (!pass && r->on) {
        pthread_mutex_lock(&relays_lock);
        pass = r->n_categories == 0;
        for (size_t i = 0; !pass && i < r->n_categories; i++)
            pass = category && strcmp(category, r->categories[i]) == 0;
        pthread_mutex_unlock(&relays_lock);
    }
    if (pass) r->host.logger(r->host.componentEnvironment, instance, status, category, message);
}

/* ---- the FMI 2.0 functions -------------------------------------------------------------------- */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    pthread_once(&once, load);
    if (!underlying) {
        fprintf(stderr, "%s: fmi2Instantiate: %s\n", instanceName ? instanceName : "?", error);
        if (functions && functions->logger)
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                              "%s", error);
        return NULL;
    }
    struct relay *r = functions ? calloc(1, sizeof *r) : NULL;
    if (!r)     /* no callbacks to relay (or no memory): pythonfmu as it is */
        return p_fmi2Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, functions, visible,
                                 loggingOn);
    r->host = *functions;
    r->mine = *functions;
    r->mine.logger = relay_logger;
    r->mine.stepFinished = NULL;    /* pythonfmu runs no asynchronous step */
    r->mine.componentEnvironment = r;
    r->on = loggingOn;
    /* pythonfmu keeps a pointer to r->mine: r lives until fmi2FreeInstance */
    fmi2Component c = p_fmi2Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &r->mine,
                                        visible, fmi2True);
    if (!c) {
        free(r);
        return NULL;
    }
    r->component = c;
    pthread_mutex_lock(&relays_lock);
    r->next = relays;
    relays = r;
    pthread_mutex_unlock(&relays_lock);
    return c;
}

/* Every other call goes to pythonfmu's function of the same name (fmi2Error where it has none).
 * Without a successful fmi2Instantiate there is no component to call them with. */
#define C fmi2Component c
#define VR const fmi2ValueReference vr[], size_t nvr
#define FORWARD(name, params, args) \
    fmi2Status name params { return p_##name ? p_##name args : fmi2Error; }

void fmi2FreeInstance(C) {
    if (p_fmi2FreeInstance) p_fmi2FreeInstance(c);
    pthread_mutex_lock(&relays_lock);
    for (struct relay **p = &relays; *p; p = &(*p)->next) {
        if ((*p)->component == c) {
            struct relay *r = *p;
            *p = r->next;
            free_categories(r);
            free(r);
            break;
        }
    }
    pthread_mutex_unlock(&relays_lock);
}

/* The host's debug-logging request is kept by the relay (pythonfmu stays on, for all categories). */
fmi2Status fmi2SetDebugLogging(C, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    if (!p_fmi2SetDebugLogging) return fmi2Error;
    struct relay *r = find_relay(c);
    if (!r) return p_fmi2SetDebugLogging(c, on, n, cats);
    pthread_mutex_lock(&relays_lock);
    free_categories(r);
    r->on = on;
    if (n && cats) {
        r->categories = calloc(n, sizeof *r->categories);
        for (size_t i = 0; r->categories && i < n; i++)
            if (cats[i]) r->categories[r->n_categories++] = strdup(cats[i]);
    }
    pthread_mutex_unlock(&relays_lock);
    return p_fmi2SetDebugLogging(c, fmi2True, 0, NULL);
}
FORWARD(fmi2SetupExperiment, (C, fmi2Boolean tol_def, fmi2Real tol, fmi2Real t0, fmi2Boolean stop_def, fmi2Real stop),
        (c, tol_def, tol, t0, stop_def, stop))
FORWARD(fmi2EnterInitializationMode, (C), (c))
FORWARD(fmi2ExitInitializationMode, (C), (c))
FORWARD(fmi2Terminate, (C), (c))
FORWARD(fmi2Reset, (C), (c))
FORWARD(fmi2GetReal, (C, VR, fmi2Real v[]), (c, vr, nvr, v))
FORWARD(fmi2GetInteger, (C, VR, fmi2Integer v[]), (c, vr, nvr, v))
FORWARD(fmi2GetBoolean, (C, VR, fmi2Boolean v[]), (c, vr, nvr, v))
FORWARD(fmi2GetString, (C, VR, fmi2String v[]), (c, vr, nvr, v))
FORWARD(fmi2SetReal, (C, VR, const fmi2Real v[]), (c, vr, nvr, v))
FORWARD(fmi2SetInteger, (C, VR, const fmi2Integer v[]), (c, vr, nvr, v))
FORWARD(fmi2SetBoolean, (C, VR, const fmi2Boolean v[]), (c, vr, nvr, v))
FORWARD(fmi2SetString, (C, VR, const fmi2String v[]), (c, vr, nvr, v))
FORWARD(fmi2GetFMUstate, (C, fmi2FMUstate *s), (c, s))
FORWARD(fmi2SetFMUstate, (C, fmi2FMUstate s), (c, s))
FORWARD(fmi2FreeFMUstate, (C, fmi2FMUstate *s), (c, s))
FORWARD(fmi2SerializedFMUstateSize, (C, fmi2FMUstate s, size_t *size), (c, s, size))
FORWARD(fmi2SerializeFMUstate, (C, fmi2FMUstate s, fmi2Byte b[], size_t size), (c, s, b, size))
FORWARD(fmi2DeSerializeFMUstate, (C, const fmi2Byte b[], size_t size, fmi2FMUstate *s), (c, b, size, s))
FORWARD(fmi2GetDirectionalDerivative, (C, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[],
        size_t nz, const fmi2Real dz[], fmi2Real dv[]), (c, u, nu, z, nz, dz, dv))
FORWARD(fmi2EnterEventMode, (C), (c))
FORWARD(fmi2NewDiscreteStates, (C, fmi2EventInfo *info), (c, info))
FORWARD(fmi2EnterContinuousTimeMode, (C), (c))
FORWARD(fmi2CompletedIntegratorStep, (C, fmi2Boolean no_set, fmi2Boolean *enter, fmi2Boolean *term),
        (c, no_set, enter, term))
FORWARD(fmi2SetTime, (C, fmi2Real t), (c, t))
FORWARD(fmi2SetContinuousStates, (C, const fmi2Real x[], size_t nx), (c, x, nx))
FORWARD(fmi2GetDerivatives, (C, fmi2Real d[], size_t nx), (c, d, nx))
FORWARD(fmi2GetEventIndicators, (C, fmi2Real e[], size_t ni), (c, e, ni))
FORWARD(fmi2GetContinuousStates, (C, fmi2Real x[], size_t nx), (c, x, nx))
FORWARD(fmi2GetNominalsOfContinuousStates, (C, fmi2Real x[], size_t nx), (c, x, nx))
FORWARD(fmi2SetRealInputDerivatives, (C, VR, const fmi2Integer order[], const fmi2Real v[]), (c, vr, nvr, order, v))
FORWARD(fmi2GetRealOutputDerivatives, (C, VR, const fmi2Integer order[], fmi2Real v[]), (c, vr, nvr, order, v))
FORWARD(fmi2DoStep, (C, fmi2Real t, fmi2Real h, fmi2Boolean no_prior), (c, t, h, no_prior))
FORWARD(fmi2CancelStep, (C), (c))
FORWARD(fmi2GetStatus, (C, const fmi2StatusKind s, fmi2Status *v), (c, s, v))
FORWARD(fmi2GetRealStatus, (C, const fmi2StatusKind s, fmi2Real *v), (c, s, v))
FORWARD(fmi2GetIntegerStatus, (C, const fmi2StatusKind s, fmi2Integer *v), (c, s, v))
FORWARD(fmi2GetBooleanStatus, (C, const fmi2StatusKind s, fmi2Boolean *v), (c, s, v))
FORWARD(fmi2GetStringStatus, (C, const fmi2StatusKind s, fmi2String *v), (c, s, v))
