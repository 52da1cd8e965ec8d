/* vib.h — the vibc runtime as a C library (libvib.so).
 *
 * Opaque handles: a VibModel is a compiled model (from .vib source or from
 * the JSON of vib_model_to_json); a VibResults holds one simulation's
 * output. Every handle has a free function; freeing NULL is a no-op.
 * Functions that can fail return NULL or a negative status, and
 * vib_last_error() then describes the failure (per thread, valid until
 * the next call on that thread). No function panics or aborts on bad
 * input: NULL, freed or invalid handles and strings, and a handle of one
 * kind passed where another is expected, are reported as errors.
 */
#ifndef VIB_H
#define VIB_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef struct VibModel VibModel;
typedef struct VibResults VibResults;
typedef struct VibSession VibSession;

#define VIB_OK 0
#define VIB_ERROR (-1)

/* The last error on this thread, or "" if none. Never NULL. */
const char *vib_last_error(void);

/* Compiles .vib source text (file_name is used in messages). NULL on error. */
VibModel *vib_model_compile(const char *source, const char *file_name);
/* Loads a model saved by vib_model_to_json (checked). NULL on error. */
VibModel *vib_model_from_json(const char *json);
/* The compiled model as JSON; free it with vib_string_free. NULL on error. */
char *vib_model_to_json(const VibModel *model);
void vib_model_free(VibModel *model);
void vib_string_free(char *s);

/* The variables a simulation records, in order, and their names
 * (borrowed: valid while the model lives). */
size_t vib_model_variable_count(const VibModel *model);
const char *vib_model_variable_name(const VibModel *model, size_t index);

/* Parameters: count/name list the ones that can change at run time (the
 * non-structural ones); set changes the value for the following
 * simulations, without compiling again; get reads the value a simulation
 * would use (of any parameter). */
size_t vib_model_parameter_count(const VibModel *model);
const char *vib_model_parameter_name(const VibModel *model, size_t index);
int vib_model_set_parameter(VibModel *model, const char *name, double value);
int vib_model_get_parameter(const VibModel *model, const char *name, double *value);

/* Start values: set changes a variable's start value for the following
 * simulations, without compiling again. It is the variable's initial value
 * when the initialization fixes it there (fixed = true, or a state), else
 * the first guess of the initialization's iteration. A start value the
 * initialization does not use (a parameter's, or that of a variable that is
 * always a known constant) is an error. get reads the start value a
 * simulation would use. */
int vib_model_set_start(VibModel *model, const char *name, double value);
int vib_model_get_start(const VibModel *model, const char *name, double *value);

/* Vibration analysis at the model's initial point (with the parameter and
 * start values set). modes: the `count` lowest modes' undamped natural
 * frequencies omega_n (rad/s) and damping ratios zeta (NaN where a mode has
 * none), sorted by omega_n; *found says how many were written. freqresp:
 * G(jw) from `input` (an input connector variable, cut from its driver,
 * or a parameter) to `output` at the n frequencies omegas (rad/s), as its
 * real and imaginary parts. */
int vib_model_modes(VibModel *model, size_t count, double *omega_n, double *zeta, size_t *found);
int vib_model_freqresp(VibModel *model, const char *input, const char *output, size_t n,
                       const double *omegas, double *re, double *im);
/* The operating point both linearize about (input NULL for modes, the
 * input's name for freqresp), as JSON (free with vib_string_free):
 * {"at", "time", "inputs": [{"name", "value", "source", "driver",
 * "frozen", "analysed"}], "states", "moved", "warnings": [{"code",
 * "message", "hint"}]}. A cut input is held at its driver's value at the
 * start time; a driver that varies with time is frozen there ("frozen"),
 * with a W0501 warning when that changes the result (a nonlinear model).
 * NULL on error. */
char *vib_model_operating_point(VibModel *model, const char *input);

/* The absolute tolerance of the following simulations for the unknowns
 * whose variables have no `nominal` (those with one get rtol*|nominal|);
 * 0 restores the default, 1e-8. */
int vib_model_set_absolute_tolerance(VibModel *model, double atol);

/* Simulates from t0 to t1 with output every dt (rtol: relative tolerance,
 * 0 for the model's). NULL on failure; vib_last_error says why. */
VibResults *vib_simulate(VibModel *model, double t0, double t1, double dt, double rtol);
void vib_results_free(VibResults *results);

/* Step by step: start at t0 (consistent initial values), advance to any
 * later time up to t1 (events are handled on the way), read variables. */
VibSession *vib_session_start(VibModel *model, double t0, double t1, double rtol);
int vib_session_advance(VibSession *session, double t);
/* Sets a top-level input of the model (`input Real u`) from the session's
 * current time on, held until set again; the integration restarts there. */
int vib_session_set_input(VibSession *session, const char *name, double value);
double vib_session_time(VibSession *session);
int vib_session_get(VibSession *session, const char *name, double *value);
void vib_session_free(VibSession *session);

/* The run's warnings (W05xx: a bound left, a motion too small for the
 * tolerances, ...), one line each; the string is borrowed (valid while the
 * results live), NULL for an index out of range. */
size_t vib_results_warning_count(const VibResults *results);
const char *vib_results_warning(const VibResults *results, size_t index);

size_t vib_results_rows(const VibResults *results);
size_t vib_results_columns(const VibResults *results);
const char *vib_results_name(const VibResults *results, size_t column);
double vib_results_time(const VibResults *results, size_t row);
/* NaN for an index out of range. */
double vib_results_value(const VibResults *results, size_t row, size_t column);
/* The index of a column by name, or -1. */
long vib_results_find(const VibResults *results, const char *name);

#ifdef __cplusplus
}
#endif

#endif /* VIB_H */
