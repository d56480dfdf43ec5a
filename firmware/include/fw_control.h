/*
 * Firmware-side control: the discrete PI family of `controllers/linear.py`
 * (svd-hanus, svd-pi, diag-pi), run from the matrices `daq export controller` writes.
 *
 *   e = r - y;  u_c = C v + D e;  u = N(u_c)                                  (compute)
 *   v <- A v + B e + H (u_a - u_c)     (H = B D^-1 with Hanus conditioning, else 0) (update)
 *
 * with N the direction-preserving saturation u / max(1, |u|_inf / limit) or a per-input
 * clip, and u_a the command that really reached the coils. The operations are done in the
 * host's order. fw_real is double unless FW_SINGLE_PRECISION is defined: see
 * firmware/README.md ("Precision") for why double is the default on the Cortex-M4F too.
 */
#ifndef DAQ_FW_CONTROL_H
#define DAQ_FW_CONTROL_H

#include <stdbool.h>

#ifdef __cplusplus
extern "C" {
#endif

#ifdef FW_SINGLE_PRECISION
typedef float fw_real;
#else
typedef double fw_real;
#endif

enum { FW_SATURATION_CLIP = 0, FW_SATURATION_PRESERVE_DIRECTION = 1 };

typedef struct {
    fw_real a[2][2], b[2][2], c[2][2], d[2][2], h[2][2];
    bool anti_windup;
    int saturation;
    fw_real input_limit;
} fw_pi_design;

typedef struct {
    const fw_pi_design *design;
    fw_real limit;
    fw_real state[2];
    fw_real error[2];
    fw_real unsaturated[2];
    fw_real proposed[2];
    bool computed;
} fw_pi;

void fw_pi_start(fw_pi *pi, const fw_pi_design *design, fw_real limit);
/* The command for this sample; does not advance the state. */
void fw_pi_compute(fw_pi *pi, const fw_real reference[2], const fw_real measurement[2],
                   fw_real proposed[2]);
/* Advance one sample, given the command that was applied. */
void fw_pi_update(fw_pi *pi, const fw_real applied[2]);

#ifdef __cplusplus
}
#endif

#endif
