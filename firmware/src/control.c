/* The discrete PI law with Hanus conditioning; see fw_control.h. */
#include "fw_control.h"

void fw_pi_start(fw_pi *pi, const fw_pi_design *design, fw_real limit) {
    pi->design = design;
    pi->limit = limit;
    for (int i = 0; i < 2; i++) {
        pi->state[i] = pi->error[i] = pi->unsaturated[i] = pi->proposed[i] = 0;
    }
    pi->computed = false;
}

static fw_real magnitude(fw_real x) { return x < 0 ? -x : x; }

void fw_pi_compute(fw_pi *pi, const fw_real reference[2], const fw_real measurement[2],
                   fw_real proposed[2]) {
    const fw_pi_design *g = pi->design;
    fw_real e[2] = {reference[0] - measurement[0], reference[1] - measurement[1]};
    for (int i = 0; i < 2; i++) {
        /* numpy's order: (C v) + (D e), each a two-term dot product. */
        fw_real cv = g->c[i][0] * pi->state[0] + g->c[i][1] * pi->state[1];
        fw_real de = g->d[i][0] * e[0] + g->d[i][1] * e[1];
        pi->unsaturated[i] = cv + de;
        pi->error[i] = e[i];
    }
    fw_real limit = pi->limit;
    if (g->saturation == FW_SATURATION_PRESERVE_DIRECTION) {
        fw_real m0 = magnitude(pi->unsaturated[0]), m1 = magnitude(pi->unsaturated[1]);
        fw_real peak = m0 > m1 ? m0 : m1;
        for (int i = 0; i < 2; i++) {
            pi->proposed[i] =
                peak <= limit ? pi->unsaturated[i] : pi->unsaturated[i] * (limit / peak);
        }
    } else {
        for (int i = 0; i < 2; i++) {
            fw_real u = pi->unsaturated[i];
            pi->proposed[i] = u > limit ? limit : u < -limit ? -limit : u;
        }
    }
    proposed[0] = pi->proposed[0];
    proposed[1] = pi->proposed[1];
    pi->computed = true;
}

void fw_pi_update(fw_pi *pi, const fw_real applied[2]) {
    const fw_pi_design *g = pi->design;
    if (!pi->computed) {
        return;
    }
    fw_real next[2];
    for (int i = 0; i < 2; i++) {
        fw_real av = g->a[i][0] * pi->state[0] + g->a[i][1] * pi->state[1];
        fw_real be = g->b[i][0] * pi->error[0] + g->b[i][1] * pi->error[1];
        next[i] = av + be;
    }
    if (g->anti_windup) {
        fw_real gap[2] = {applied[0] - pi->unsaturated[0], applied[1] - pi->unsaturated[1]};
        for (int i = 0; i < 2; i++) {
            next[i] += g->h[i][0] * gap[0] + g->h[i][1] * gap[1];
        }
    }
    pi->state[0] = next[0];
    pi->state[1] = next[1];
    pi->computed = false;
}
