/*
 * Not board glue: a stand-in board so the core links into a Cortex-M4F image whose flash
 * and RAM arm-none-eabi-size can measure. Each function touches a volatile, so nothing the
 * core calls is optimised away; none of it drives hardware.
 */
#include "daq_fw.h"

static volatile int16_t pwm_sink[2];
static volatile uint32_t clock_ms;
static volatile uint8_t byte_sink;
static volatile int16_t sensor_source[2];

static void probe_set_pwm(void *context, int16_t u1, int16_t u2) {
    (void)context;
    pwm_sink[0] = u1;
    pwm_sink[1] = u2;
}

static bool probe_read_sensor(void *context, fw_sample *sample) {
    (void)context;
    sample->time_us = clock_ms * 1000u;
    sample->yaw = sensor_source[0];
    sample->pitch = sensor_source[1];
    return true;
}

static void probe_write(void *context, const uint8_t *data, size_t length) {
    (void)context;
    for (size_t i = 0; i < length; i++) {
        byte_sink = data[i];
    }
}

static uint32_t probe_millis(void *context) {
    (void)context;
    return clock_ms;
}

static const fw_board board = {0, probe_set_pwm, probe_read_sensor, probe_write, probe_millis,
                               100};
static fw_core core;
static uint8_t received[64];

int main(void) {
    fw_init(&core, &board);
    for (;;) {
        fw_rx(&core, received, byte_sink % sizeof received);
        fw_poll(&core);
        if (byte_sink == 0xAA) {
            fw_disconnected(&core);
        }
    }
}
