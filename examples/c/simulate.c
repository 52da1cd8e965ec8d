/* A C program embedding vibc through its C API (capi/include/vib.h):
 * compile the seed's Example 1 from its .vib file, set the spring
 * stiffness, simulate, print the mass's position at a few times, step
 * through it as a co-simulation master would, start it again from other
 * initial values, save the
 * compiled model as JSON and load it back, and show that bad calls are
 * errors, not crashes.
 *
 *   cc examples/c/simulate.c -Icapi/include -Ltarget/release -lvib \
 *      -Wl,-rpath,target/release -o simulate
 *   ./simulate examples/spring_mass_damper.vib
 */
#include <stdio.h>
#include <stdlib.h>
#include "vib.h"

static char *read_file(const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *text = malloc((size_t)n + 1);
    if (text && fread(text, 1, (size_t)n, f) != (size_t)n) { free(text); text = NULL; }
    if (text) text[n] = '\0';
    fclose(f);
    return text;
}

int main(int argc, char **argv) {
    if (argc < 2) { fprintf(stderr, "usage: %s MODEL.vib\n", argv[0]); return 2; }
    char *source = read_file(argv[1]);
    if (!source) { fprintf(stderr, "cannot read %s\n", argv[1]); return 1; }
    VibModel *model = vib_model_compile(source, argv[1]);
    free(source);
    if (!model) { fprintf(stderr, "%s\n", vib_last_error()); return 1; }
    printf("variables %zu\n", vib_model_variable_count(model));
    /* The parameters that can change without compiling again. */
    for (size_t i = 0; i < vib_model_parameter_count(model); i++)
        printf("parameter %s\n", vib_model_parameter_name(model, i));

    if (vib_model_set_parameter(model, "springDamper.c", 2000.0) != VIB_OK) {
        fprintf(stderr, "%s\n", vib_last_error());
        return 1;
    }
    double k = 0.0;
    vib_model_get_parameter(model, "springDamper.c", &k);
    printf("k %.17g\n", k);

    VibResults *r = vib_simulate(model, 0.0, 10.0, 0.5, 1e-9);
    if (!r) { fprintf(stderr, "%s\n", vib_last_error()); return 1; }
    long s = vib_results_find(r, "mass.s");
    for (size_t i = 0; i < vib_results_rows(r); i++)
        printf("x %.17g %.17g\n", vib_results_time(r, i), vib_results_value(r, i, (size_t)s));
    vib_results_free(r);

    /* Step by step, as a co-simulation master would: 0.25 s at a time. */
    VibSession *session = vib_session_start(model, 0.0, 10.0, 1e-9);
    if (!session) { fprintf(stderr, "%s\n", vib_last_error()); return 1; }
    for (int k = 1; k <= 40; k++) {
        double x = 0.0;
        if (vib_session_advance(session, 0.25 * k) != VIB_OK || vib_session_get(session, "mass.s", &x) != VIB_OK) {
            fprintf(stderr, "%s\n", vib_last_error());
            return 1;
        }
        if (k % 8 == 0) printf("step %.17g %.17g\n", vib_session_time(session), x);
    }
    vib_session_free(session);

    /* Other initial values, without compiling again. */
    if (vib_model_set_start(model, "mass.s", -0.02) != VIB_OK || vib_model_set_start(model, "mass.v", 0.5) != VIB_OK) {
        fprintf(stderr, "%s\n", vib_last_error());
        return 1;
    }
    double x0 = 0.0;
    vib_model_get_start(model, "mass.s", &x0);
    printf("start %.17g\n", x0);
    r = vib_simulate(model, 0.0, 10.0, 0.5, 1e-9);
    if (!r) { fprintf(stderr, "%s\n", vib_last_error()); return 1; }
    for (size_t i = 0; i < vib_results_rows(r); i++)
        printf("restarted %.17g %.17g\n", vib_results_time(r, i), vib_results_value(r, i, (size_t)s));
    vib_results_free(r);

    /* Compile once, simulate later. */
    char *json = vib_model_to_json(model);
    VibModel *again = vib_model_from_json(json);
    vib_string_free(json);
    printf("reloaded %s\n", again ? "yes" : vib_last_error());

    /* Bad calls: reported, not crashes. (vib_last_error() is read after
     * the call it describes: C leaves the order of arguments open.) */
    int status = vib_model_set_parameter(NULL, "k", 1.0);
    printf("null %d: %s\n", status, vib_last_error());
    status = vib_model_set_parameter(model, "springDamper.q", 1.0);
    printf("unknown %d: %s\n", status, vib_last_error());
    status = vib_model_set_start(model, "springDamper.c", 1.0);
    printf("start of a parameter %d: %s\n", status, vib_last_error());
    vib_model_free(model);
    status = vib_model_set_parameter(model, "springDamper.c", 1.0);
    printf("freed %d: %s\n", status, vib_last_error());
    VibModel *bad = vib_model_compile("model M\n  Reall x;\nend M;\n", "bad.vib");
    printf("bad source %s: %s\n", bad ? "compiled" : "NULL", vib_last_error());
    vib_model_free(again);
    return 0;
}
