/* A board for the C tests: a settable clock and sensor, every PWM and byte recorded. */
#ifndef DAQ_FW_FAKE_BOARD_H
#define DAQ_FW_FAKE_BOARD_H

#include <string.h>

#include "daq_fw.h"

#define FAKE_OUT 65536

typedef struct {
    uint32_t ms;
    fw_sample sample;
    bool fresh;
    int16_t pwm[2];
    unsigned pwm_calls;
    uint8_t out[FAKE_OUT];
    size_t out_length;
} fake_board;

static void fake_set_pwm(void *c, int16_t u1, int16_t u2) {
    fake_board *b = c;
    b->pwm[0] = u1;
    b->pwm[1] = u2;
    b->pwm_calls++;
}

static bool fake_read_sensor(void *c, fw_sample *s) {
    fake_board *b = c;
    *s = b->sample;
    bool fresh = b->fresh;
    b->fresh = false;
    return fresh;
}

static void fake_write(void *c, const uint8_t *data, size_t n) {
    fake_board *b = c;
    if (b->out_length + n <= FAKE_OUT) {
        memcpy(b->out + b->out_length, data, n);
        b->out_length += n;
    }
}

static uint32_t fake_millis(void *c) { return ((fake_board *)c)->ms; }

static fw_board fake_make(fake_board *b) {
    memset(b, 0, sizeof *b);
    fw_board board = {b, fake_set_pwm, fake_read_sensor, fake_write, fake_millis, 100};
    return board;
}

#endif
