/*
 * The limb's firmware core: the daq link protocol (docs/protocol.md, version 1), the limb's
 * state machine and safety duties, and firmware-side control. Portable C11, no board code,
 * no dynamic memory, no I/O of its own.
 *
 * The board is four functions the core calls (fw_board) and the core exports one for the
 * board's receive path (fw_rx); the board's main loop calls fw_poll often (every
 * millisecond or faster) and fw_disconnected when a BLE central goes away.
 * firmware/README.md documents each function precisely for whoever ports it.
 */
#ifndef DAQ_FW_H
#define DAQ_FW_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "fw_control.h"
#include "fw_link.h"

#ifdef __cplusplus
extern "C" {
#endif

#define FW_VERSION_MAJOR 1
#define FW_VERSION_MINOR 0

/* TELEMETRY flags (docs/protocol.md §4). */
enum {
    FW_FLAG_WATCHDOG = 0x01,
    FW_FLAG_PWM_MODE = 0x02,
    FW_FLAG_REFERENCE_MODE = 0x04,
    FW_FLAG_SENSOR_FAULT = 0x08,
    FW_FLAG_DUTY_LIMITED = 0x10,
    FW_FLAG_RX_ERROR = 0x20,
    FW_FLAG_STALE = 0x40,
};

/* HELLO_REPLY capability bits. */
enum { FW_CAP_PWM = 0x01, FW_CAP_REFERENCE = 0x02 };

/* ACK results. */
enum {
    FW_RESULT_OK = 0,
    FW_RESULT_UNKNOWN_TYPE = 1,
    FW_RESULT_BAD_LENGTH = 2,
    FW_RESULT_BAD_VALUE = 3,
    FW_RESULT_UNKNOWN_PARAM = 4,
    FW_RESULT_NOT_IN_SESSION = 5,
};

/* CONFIG parameters. */
enum {
    FW_PARAM_WATCHDOG_MS = 1,
    FW_PARAM_TELEMETRY_HZ = 2,
    FW_PARAM_MAX_DUTY = 3,
    FW_PARAM_CONTROL_KP_MILLI = 4,
    FW_PARAM_CONTROL_KI_MILLI = 5,
    FW_PARAM_SESSION_TIMEOUT_MS = 6,
    FW_PARAM_COUNT = 7, /* ids run 1 .. FW_PARAM_COUNT - 1 */
};

/* Per-coil thermal budget: each coil's mean duty over a sliding window stays within a
 * limit, in integer duty-milliseconds. Build-time settings (protocol version 1 has no
 * CONFIG parameter for them); the budget survives HELLO, so a host cannot reset it. */
#ifndef FW_THERMAL_WINDOW_S
#define FW_THERMAL_WINDOW_S 20 /* the window, in whole seconds (one bin per second) */
#endif
#ifndef FW_THERMAL_MAX_MEAN_DUTY
#define FW_THERMAL_MAX_MEAN_DUTY 8000 /* largest mean duty per coil, 1/10000 */
#endif
#ifndef FW_THERMAL_HOLD_MS
#define FW_THERMAL_HOLD_MS 10 /* how long a new command is assumed to be held */
#endif
#define FW_THERMAL_BIN_MS 1000u
#define FW_THERMAL_BINS FW_THERMAL_WINDOW_S

typedef struct {
    uint32_t time_us; /* when the sensor took the sample, on the board's clock */
    int16_t yaw;      /* 1/32 degree; FW_ANGLE_INVALID: the sensor could not be read */
    int16_t pitch;
} fw_sample;

/* The board: everything the core needs from the hardware. Every function is called from
 * fw_rx, fw_poll or fw_disconnected, never from an interrupt. */
typedef struct {
    void *context; /* handed back to every function */
    /* Drive the coils: duties in 1/10000 of full scale, -10000 .. 10000 (already limited). */
    void (*set_pwm)(void *context, int16_t u1, int16_t u2);
    /* Fill *sample with the newest sensor sample; true if it is new since the last call. */
    bool (*read_sensor)(void *context, fw_sample *sample);
    /* Queue bytes for the host (UART or one NUS notification per call: one whole frame). */
    void (*write)(void *context, const uint8_t *data, size_t length);
    /* Milliseconds since boot; wraps at 2^32. */
    uint32_t (*millis)(void *context);
    uint16_t sensor_hz; /* the sensor's sample rate, Hz (also the controller's rate) */
} fw_board;

typedef struct {
    uint32_t rx_bytes;
    uint32_t rx_frames;
    uint32_t rx_bad_frames;
    uint32_t rx_bad[FW_BAD_KINDS]; /* by kind */
    uint32_t tx_frames;
    uint32_t commands;
    uint32_t watchdog_trips;
    uint32_t sessions;
    uint32_t stops;
    uint32_t session_timeouts;
    uint32_t duty_limited;  /* commands cut by MAX_DUTY */
    uint32_t thermal_cuts;  /* commands cut by the thermal budget */
    uint32_t sensor_faults; /* samples the sensor could not deliver */
} fw_stats;

typedef enum { FW_IDLE = 0, FW_PWM = 1, FW_REFERENCE = 2 } fw_mode;

typedef struct {
    uint32_t energy[FW_THERMAL_BINS + 1][4]; /* duty-ms per coil (u1+, u1-, u2+, u2-) per bin */
    uint32_t bin_start_ms;                   /* start of the current bin */
    uint8_t current;                         /* index of the current bin */
    uint32_t charged_ms;                     /* time charged up to */
} fw_thermal;

/* One step of firmware-side control, as it ran (degrees; duties in [-1, 1] and 1/10000). */
typedef struct {
    double reference[2];
    double measurement[2];
    double unsaturated[2];
    double proposed[2];
    int16_t applied[2];
} fw_control_step;

typedef struct {
    const fw_board *board;
    fw_decoder decoder;
    fw_stats stats;
    fw_thermal thermal;
    fw_pi controller;
    bool control_available; /* a controller was built in and its rate is the sensor's */
    bool controller_running;
    uint32_t control_steps;
    fw_control_step last_step;
    bool session;
    fw_mode mode;
    int32_t config[FW_PARAM_COUNT];
    uint16_t tx_seq;
    bool rx_seq_known;
    uint16_t rx_seq;
    uint16_t session_bad_frames;
    uint16_t session_watchdog_trips;
    int16_t commanded[2]; /* the last command, after MAX_DUTY, before the thermal budget */
    int16_t applied[2];   /* the duties on the coils now */
    uint8_t flags;        /* WATCHDOG, DUTY_LIMITED: kept between telemetry frames */
    bool rx_error_pending;
    uint32_t now_ms;
    uint32_t last_command_ms;
    uint32_t last_rx_ms;
    uint32_t last_telemetry_ms;
    uint16_t decimate;
    fw_sample last_sample;
    bool pending_fresh; /* the sample read at HELLO was new and is not sent yet */
    fw_real reference[2]; /* degrees */
} fw_core;

/* Boot: everything off, no session. */
void fw_init(fw_core *fw, const fw_board *board);
/* Bytes from the host, in any chunking. Call from the main loop, not an interrupt. */
void fw_rx(fw_core *fw, const uint8_t *data, size_t length);
/* Run the watchdog, the session timer, the thermal budget, firmware-side control and
 * telemetry up to board->millis(). */
void fw_poll(fw_core *fw);
/* A BLE central disconnected: PWM off at once, the session is over. */
void fw_disconnected(fw_core *fw);

/* Read-only views, for the board's diagnostics and the tests. */
const fw_stats *fw_get_stats(const fw_core *fw);
uint8_t fw_capabilities(const fw_core *fw);
bool fw_in_session(const fw_core *fw);
fw_mode fw_get_mode(const fw_core *fw);
void fw_get_applied(const fw_core *fw, int16_t applied[2]);
/* The number of control steps run so far, and the last one in *step. */
uint32_t fw_last_control_step(const fw_core *fw, fw_control_step *step);
/* sizeof(fw_core), for callers that allocate it without this header (the tests' ctypes). */
size_t fw_core_size(void);

#ifdef __cplusplus
}
#endif

#endif
