/* Every function vib.h declares, compiled through the header and called
 * with NULL handles: each returns its failure value and says why in
 * vib_last_error (the free functions do nothing, as for NULL they should).
 * capi/tests/c_program.rs compiles this with -Wall -Werror against
 * libvib.so, checks that it calls every function of the header, and reads
 * its lines: "NAME RESULT ERROR", ERROR "-" when there is none.
 */
#include <math.h>
#include <stdio.h>
#include "vib.h"

static void report(const char *name, const char *result) {
    const char *error = vib_last_error();
    printf("%s %s %s\n", name, result, error[0] ? error : "-");
}

static const char *pointer(const void *p) { return p ? "pointer" : "NULL"; }
static const char *status(int s) { return s == VIB_ERROR ? "VIB_ERROR" : s == VIB_OK ? "VIB_OK" : "other"; }
static const char *count(size_t n) { return n == 0 ? "0" : "other"; }
static const char *number(double x) { return isnan(x) ? "NaN" : "other"; }

int main(void) {
    double x = 0.0, w = 1.0, re = 0.0, im = 0.0, omega = 0.0, zeta = 0.0;
    size_t found = 0;

    report("vib_last_error", pointer(vib_last_error()));
    report("vib_model_compile", pointer(vib_model_compile(NULL, NULL)));
    /* The kind of that failure: a NULL argument. */
    report("vib_last_error_kind", vib_last_error_kind() == VIB_ERROR_ARGUMENT ? "VIB_ERROR_ARGUMENT" : "other");
    report("vib_model_from_json", pointer(vib_model_from_json(NULL)));
    report("vib_model_to_json", pointer(vib_model_to_json(NULL)));
    vib_string_free(NULL);
    report("vib_string_free", "void");
    vib_model_free(NULL);
    report("vib_model_free", "void");
    report("vib_model_variable_count", count(vib_model_variable_count(NULL)));
    report("vib_model_variable_name", pointer(vib_model_variable_name(NULL, 0)));
    report("vib_model_parameter_count", count(vib_model_parameter_count(NULL)));
    report("vib_model_parameter_name", pointer(vib_model_parameter_name(NULL, 0)));
    report("vib_model_set_parameter", status(vib_model_set_parameter(NULL, "k", 1.0)));
    report("vib_model_set_absolute_tolerance", status(vib_model_set_absolute_tolerance(NULL, 0.0)));
    report("vib_model_get_parameter", status(vib_model_get_parameter(NULL, "k", &x)));
    report("vib_model_set_start", status(vib_model_set_start(NULL, "x", 1.0)));
    report("vib_model_get_start", status(vib_model_get_start(NULL, "x", &x)));
    report("vib_model_modes", status(vib_model_modes(NULL, 1, &omega, &zeta, &found)));
    report("vib_model_freqresp", status(vib_model_freqresp(NULL, "u", "y", 1, &w, &re, &im)));
    report("vib_model_operating_point", pointer(vib_model_operating_point(NULL, NULL)));
    report("vib_simulate", pointer(vib_simulate(NULL, 0.0, 1.0, 0.1, 0.0)));
    report("vib_session_start", pointer(vib_session_start(NULL, 0.0, 1.0, 0.0)));
    report("vib_session_advance", status(vib_session_advance(NULL, 1.0)));
    report("vib_session_set_input", status(vib_session_set_input(NULL, "u", 1.0)));
    report("vib_session_time", number(vib_session_time(NULL)));
    report("vib_session_get", status(vib_session_get(NULL, "x", &x)));
    vib_session_free(NULL);
    report("vib_session_free", "void");
    vib_results_free(NULL);
    report("vib_results_free", "void");
    report("vib_results_rows", count(vib_results_rows(NULL)));
    report("vib_results_columns", count(vib_results_columns(NULL)));
    report("vib_results_name", pointer(vib_results_name(NULL, 0)));
    report("vib_results_time", number(vib_results_time(NULL, 0)));
    report("vib_results_value", number(vib_results_value(NULL, 0, 0)));
    report("vib_results_find", vib_results_find(NULL, "x") == -1 ? "-1" : "other");
    report("vib_results_warning_count", count(vib_results_warning_count(NULL)));
    report("vib_results_warning", pointer(vib_results_warning(NULL, 0)));
    return 0;
}
