/*
 * The limb's side of docs/protocol.md: the session, the messages, the safety duties and
 * firmware-side control. Behaviour follows the spec; where the spec leaves a choice, the
 * Python emulator's (daq/emulator/firmware.py), so the two can be compared byte for byte.
 */
#include "daq_fw.h"

#include <string.h>

#ifndef FW_NO_CONTROLLER
#include "daq_controller.h"
#if defined(FW_SINGLE_PRECISION) && defined(__GNUC__)
/* The header's doubles, rounded to the nearest float on purpose. */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wfloat-conversion"
#endif
static const fw_pi_design DESIGN = {
    .a = DAQ_CONTROLLER_A,
    .b = DAQ_CONTROLLER_B,
    .c = DAQ_CONTROLLER_C,
    .d = DAQ_CONTROLLER_D,
    .h = DAQ_CONTROLLER_H,
    .anti_windup = DAQ_CONTROLLER_ANTI_WINDUP,
    .saturation = DAQ_CONTROLLER_SATURATION,
    .input_limit = DAQ_CONTROLLER_INPUT_LIMIT,
};
#if defined(FW_SINGLE_PRECISION) && defined(__GNUC__)
#pragma GCC diagnostic pop
#endif
#define KP_DEFAULT DAQ_CONTROLLER_KP_MILLI
#define KI_DEFAULT DAQ_CONTROLLER_KI_MILLI
#else
#define KP_DEFAULT 2000
#define KI_DEFAULT 1500
#endif

/* CONFIG parameters, by id: lowest, highest. */
static const int32_t PARAM_LOW[FW_PARAM_COUNT] = {0, 20, 1, 0, 0, 0, 100};
static const int32_t PARAM_HIGH[FW_PARAM_COUNT] = {0, 10000, 1000, 10000, 100000, 100000, 60000};

#define CAPACITY ((uint32_t)FW_THERMAL_WINDOW_S * 1000u * (uint32_t)FW_THERMAL_MAX_MEAN_DUTY)

static uint32_t elapsed(uint32_t now, uint32_t since) { return now - since; }

/* -- the thermal budget ------------------------------------------------------------------ */

static void coil_duties(const int16_t u[2], uint32_t duty[4]) {
    duty[0] = u[0] > 0 ? (uint32_t)u[0] : 0;
    duty[1] = u[0] < 0 ? (uint32_t)(-(int32_t)u[0]) : 0;
    duty[2] = u[1] > 0 ? (uint32_t)u[1] : 0;
    duty[3] = u[1] < 0 ? (uint32_t)(-(int32_t)u[1]) : 0;
}

static void thermal_init(fw_thermal *th, uint32_t now) {
    memset(th, 0, sizeof *th);
    th->bin_start_ms = now;
    th->charged_ms = now;
}

/* Charge the duties held since the last charge, bin by bin. */
static void thermal_charge(fw_thermal *th, const int16_t held[2], uint32_t now) {
    uint32_t duty[4];
    coil_duties(held, duty);
    if (elapsed(now, th->charged_ms) >= (FW_THERMAL_BINS + 1) * FW_THERMAL_BIN_MS) {
        /* A long gap: the whole window was spent at these duties. */
        for (int k = 0; k <= FW_THERMAL_BINS; k++) {
            for (int i = 0; i < 4; i++) {
                th->energy[k][i] = duty[i] * FW_THERMAL_BIN_MS;
            }
        }
        th->bin_start_ms = th->charged_ms = now;
        return;
    }
    while (elapsed(now, th->charged_ms) > 0) {
        uint32_t into = elapsed(now, th->bin_start_ms);
        uint32_t upto = into >= FW_THERMAL_BIN_MS ? th->bin_start_ms + FW_THERMAL_BIN_MS : now;
        uint32_t dt = elapsed(upto, th->charged_ms);
        for (int i = 0; i < 4; i++) {
            th->energy[th->current][i] += duty[i] * dt;
        }
        th->charged_ms = upto;
        if (into >= FW_THERMAL_BIN_MS) {
            th->current = (uint8_t)((th->current + 1) % (FW_THERMAL_BINS + 1));
            memset(th->energy[th->current], 0, sizeof th->energy[th->current]);
            th->bin_start_ms = upto;
        }
    }
}

/* The command the budget allows from now on, the whole vector scaled (keeping its
 * direction) so the hottest coil just fits if held FW_THERMAL_HOLD_MS; true if cut. */
static bool thermal_limit(const fw_thermal *th, const int16_t u[2], int16_t out[2]) {
    uint32_t duty[4];
    coil_duties(u, duty);
    uint32_t best_allowed = 1, best_duty = 1; /* the smallest allowed/duty ratio, if < 1 */
    bool cut = false;
    for (int i = 0; i < 4; i++) {
        if (duty[i] == 0) {
            continue;
        }
        uint32_t used = 0;
        for (int k = 0; k <= FW_THERMAL_BINS; k++) {
            used += th->energy[k][i];
        }
        uint32_t room = used < CAPACITY ? CAPACITY - used : 0;
        uint32_t allowed = room / FW_THERMAL_HOLD_MS;
        if (duty[i] > allowed &&
            (!cut || (uint64_t)allowed * best_duty < (uint64_t)best_allowed * duty[i])) {
            best_allowed = allowed;
            best_duty = duty[i];
            cut = true;
        }
    }
    for (int j = 0; j < 2; j++) {
        int64_t v = cut ? (int64_t)u[j] * (int64_t)best_allowed / (int64_t)best_duty : u[j];
        out[j] = (int16_t)v;
    }
    return cut;
}

/* -- sending ----------------------------------------------------------------------------- */

static void transmit(fw_core *fw, uint8_t type, const uint8_t *payload, size_t length) {
    uint8_t wire[FW_MAX_WIRE];
    size_t n = fw_frame_encode(type, fw->tx_seq, payload, length, wire);
    fw->tx_seq++;
    fw->stats.tx_frames++;
    fw->board->write(fw->board->context, wire, n);
}

static void ack(fw_core *fw, uint16_t seq, uint8_t type, uint8_t result) {
    uint8_t p[4];
    fw_put_u16(p, seq);
    p[2] = type;
    p[3] = result;
    transmit(fw, FW_MSG_ACK, p, sizeof p);
}

static uint16_t saturating(uint16_t count) { return count == 0xFFFF ? count : (uint16_t)(count + 1); }

/* -- the coils --------------------------------------------------------------------------- */

static void set_coils(fw_core *fw, const int16_t u[2]) {
    fw->applied[0] = u[0];
    fw->applied[1] = u[1];
    fw->board->set_pwm(fw->board->context, u[0], u[1]);
}

static void off(fw_core *fw) {
    fw->mode = FW_IDLE;
    fw->controller_running = false;
    fw->commanded[0] = fw->commanded[1] = 0;
    if (fw->applied[0] != 0 || fw->applied[1] != 0) {
        static const int16_t zero[2] = {0, 0};
        set_coils(fw, zero);
    }
}

/* Apply a command in 1/10000: MAX_DUTY, then the thermal budget. */
static void apply(fw_core *fw, int32_t u1, int32_t u2) {
    int32_t limit = fw->config[FW_PARAM_MAX_DUTY];
    int32_t raw[2] = {u1, u2};
    bool limited = false;
    for (int j = 0; j < 2; j++) {
        int32_t v = raw[j] > limit ? limit : raw[j] < -limit ? -limit : raw[j];
        limited = limited || v != raw[j];
        fw->commanded[j] = (int16_t)v;
    }
    if (limited) {
        fw->stats.duty_limited++;
    }
    int16_t allowed[2];
    if (thermal_limit(&fw->thermal, fw->commanded, allowed)) {
        fw->stats.thermal_cuts++;
        limited = true;
    }
    if (limited) {
        fw->flags |= FW_FLAG_DUTY_LIMITED;
    } else {
        fw->flags &= (uint8_t)~FW_FLAG_DUTY_LIMITED;
    }
    set_coils(fw, allowed);
}

static void command(fw_core *fw) {
    fw->last_command_ms = fw->now_ms;
    fw->flags &= (uint8_t)~FW_FLAG_WATCHDOG;
}

/* -- time -------------------------------------------------------------------------------- */

static void advance_time(fw_core *fw) {
    uint32_t now = fw->board->millis(fw->board->context);
    if ((int32_t)(now - fw->now_ms) < 0) {
        return; /* time never runs backwards */
    }
    fw->now_ms = now;
    thermal_charge(&fw->thermal, fw->applied, now);
    if (fw->applied[0] != 0 || fw->applied[1] != 0) {
        int16_t allowed[2];
        if (thermal_limit(&fw->thermal, fw->commanded, allowed) &&
            (allowed[0] != fw->applied[0] || allowed[1] != fw->applied[1])) {
            fw->stats.thermal_cuts++;
            fw->flags |= FW_FLAG_DUTY_LIMITED;
            set_coils(fw, allowed);
        }
    }
    if (fw->mode != FW_IDLE &&
        elapsed(now, fw->last_command_ms) > (uint32_t)fw->config[FW_PARAM_WATCHDOG_MS]) {
        off(fw);
        fw->flags |= FW_FLAG_WATCHDOG;
        fw->stats.watchdog_trips++;
        fw->session_watchdog_trips = saturating(fw->session_watchdog_trips);
    }
    if (fw->session &&
        elapsed(now, fw->last_rx_ms) > (uint32_t)fw->config[FW_PARAM_SESSION_TIMEOUT_MS]) {
        off(fw);
        fw->session = false;
        fw->stats.session_timeouts++;
    }
}

/* -- control ----------------------------------------------------------------------------- */

static void start_controller(fw_core *fw) {
#ifndef FW_NO_CONTROLLER
    fw_real limit = (fw_real)fw->config[FW_PARAM_MAX_DUTY] / (fw_real)FW_DUTY_FULL_SCALE;
    if (limit <= 0) {
        limit = (fw_real)1e-6;
    }
    if (DESIGN.input_limit < limit) {
        limit = DESIGN.input_limit;
    }
    fw_pi_start(&fw->controller, &DESIGN, limit);
    fw->controller_running = true;
#else
    (void)fw;
#endif
}

static int32_t to_counts(fw_real duty) {
    /* Half away from zero; the argument is within the saturation limit (|duty| <= 1). */
    fw_real scaled = duty * (fw_real)FW_DUTY_FULL_SCALE;
    return scaled >= 0 ? (int32_t)(scaled + (fw_real)0.5) : -(int32_t)(-scaled + (fw_real)0.5);
}

static void firmware_control(fw_core *fw, const fw_sample *sample) {
    if (sample->yaw == FW_ANGLE_INVALID || sample->pitch == FW_ANGLE_INVALID) {
        off(fw); /* no control on a broken sensor */
        return;
    }
    fw_real measured[2] = {(fw_real)sample->yaw / 32, (fw_real)sample->pitch / 32};
    fw_real proposed[2];
    fw_pi_compute(&fw->controller, fw->reference, measured, proposed);
    for (int j = 0; j < 2; j++) {
        /* NaN or beyond the limit (never, by construction): switch off, do not guess. */
        if (!(proposed[j] >= -1 && proposed[j] <= 1)) {
            off(fw);
            return;
        }
    }
    apply(fw, to_counts(proposed[0]), to_counts(proposed[1]));
    fw_real applied[2] = {(fw_real)fw->applied[0] / (fw_real)FW_DUTY_FULL_SCALE,
                          (fw_real)fw->applied[1] / (fw_real)FW_DUTY_FULL_SCALE};
    fw_pi_update(&fw->controller, applied);
    fw->control_steps++;
    for (int j = 0; j < 2; j++) {
        fw->last_step.reference[j] = (double)fw->reference[j];
        fw->last_step.measurement[j] = (double)measured[j];
        fw->last_step.unsaturated[j] = (double)fw->controller.unsaturated[j];
        fw->last_step.proposed[j] = (double)proposed[j];
        fw->last_step.applied[j] = fw->applied[j];
    }
}

/* -- receiving --------------------------------------------------------------------------- */

static void hello(fw_core *fw, uint16_t seq, uint8_t version) {
    off(fw);
    fw->tx_seq = 0;
    if (version == FW_PROTOCOL_VERSION) {
        fw->session = true;
        fw->stats.sessions++;
        fw->config[FW_PARAM_WATCHDOG_MS] = 500;
        fw->config[FW_PARAM_TELEMETRY_HZ] = fw->board->sensor_hz;
        fw->config[FW_PARAM_MAX_DUTY] = FW_DUTY_FULL_SCALE;
        fw->config[FW_PARAM_CONTROL_KP_MILLI] = KP_DEFAULT;
        fw->config[FW_PARAM_CONTROL_KI_MILLI] = KI_DEFAULT;
        fw->config[FW_PARAM_SESSION_TIMEOUT_MS] = 3000;
        fw->rx_seq_known = true;
        fw->rx_seq = seq;
        fw->last_rx_ms = fw->now_ms;
        fw->flags = 0;
        fw->last_telemetry_ms = fw->now_ms;
        /* The newest reading now, so even a first STALE telemetry repeats a real one; a
         * sample that is new is still sent as new at the next poll. */
        fw->pending_fresh = fw->board->read_sensor(fw->board->context, &fw->last_sample);
        fw->session_bad_frames = 0;
        fw->session_watchdog_trips = 0;
    } else {
        fw->session = false;
    }
    int32_t hz = fw->config[FW_PARAM_TELEMETRY_HZ];
    if (hz > fw->board->sensor_hz) {
        hz = fw->board->sensor_hz;
    }
    uint8_t p[8] = {FW_PROTOCOL_VERSION, FW_VERSION_MAJOR, FW_VERSION_MINOR,
                    fw_capabilities(fw)};
    fw_put_u16(p + 4, (uint16_t)hz);
    fw_put_u16(p + 6, (uint16_t)fw->config[FW_PARAM_WATCHDOG_MS]);
    transmit(fw, FW_MSG_HELLO_REPLY, p, sizeof p);
}

static uint8_t configure(fw_core *fw, uint8_t param, int32_t value) {
    if (param < 1 || param >= FW_PARAM_COUNT) {
        return FW_RESULT_UNKNOWN_PARAM;
    }
    if (value < PARAM_LOW[param] || value > PARAM_HIGH[param]) {
        return FW_RESULT_BAD_VALUE;
    }
    bool gain = param == FW_PARAM_CONTROL_KP_MILLI || param == FW_PARAM_CONTROL_KI_MILLI;
#ifndef FW_NO_CONTROLLER
    /* The gains are built into the exported matrices: refuse others rather than let the
     * host believe a gain runs that does not. */
    if (gain && value != (param == FW_PARAM_CONTROL_KP_MILLI ? KP_DEFAULT : KI_DEFAULT)) {
        return FW_RESULT_BAD_VALUE;
    }
#endif
    fw->config[param] = value;
    if (param == FW_PARAM_MAX_DUTY &&
        (fw->applied[0] > value || fw->applied[0] < -value || fw->applied[1] > value ||
         fw->applied[1] < -value)) {
        apply(fw, fw->commanded[0], fw->commanded[1]); /* a lower limit acts at once */
    }
    if (gain && fw->controller_running) {
        start_controller(fw);
    }
    return FW_RESULT_OK;
}

/* Is seq a new frame (a step forward of 1 .. 32767)? */
static bool observe(fw_core *fw, uint16_t seq) {
    if (!fw->rx_seq_known) {
        fw->rx_seq_known = true;
        fw->rx_seq = seq;
        return true;
    }
    uint16_t step = (uint16_t)(seq - fw->rx_seq);
    if (step == 0 || step >= 0x8000u) {
        return false;
    }
    fw->rx_seq = seq;
    return true;
}

static void handle(fw_core *fw, const fw_frame *f) {
    if (f->type == FW_MSG_HELLO) {
        hello(fw, f->seq, f->payload[0]);
        return;
    }
    if (!fw->session) {
        ack(fw, f->seq, f->type, FW_RESULT_NOT_IN_SESSION);
        return;
    }
    if (!observe(fw, f->seq)) {
        return; /* a repeat or an old frame: never let an old command override a new one */
    }
    fw->last_rx_ms = fw->now_ms;
    switch (f->type) {
    case FW_MSG_PWM:
        fw->stats.commands++;
        command(fw);
        fw->mode = FW_PWM;
        apply(fw, fw_get_i16(f->payload), fw_get_i16(f->payload + 2));
        break;
    case FW_MSG_REFERENCE: {
        if (!fw->control_available) {
            ack(fw, f->seq, f->type, FW_RESULT_UNKNOWN_TYPE);
            return;
        }
        int16_t yaw = fw_get_i16(f->payload), pitch = fw_get_i16(f->payload + 2);
        if (yaw == FW_ANGLE_INVALID || pitch == FW_ANGLE_INVALID) {
            ack(fw, f->seq, f->type, FW_RESULT_BAD_VALUE);
            return;
        }
        fw->stats.commands++;
        command(fw);
        if (fw->mode != FW_REFERENCE) {
            start_controller(fw);
        }
        fw->mode = FW_REFERENCE;
        fw->reference[0] = (fw_real)yaw / 32;
        fw->reference[1] = (fw_real)pitch / 32;
        break;
    }
    case FW_MSG_HEARTBEAT: {
        uint8_t p[10];
        fw_put_u16(p, f->seq);
        fw_put_u32(p + 2, fw->now_ms * 1000u);
        fw_put_u16(p + 6, fw->session_bad_frames);
        fw_put_u16(p + 8, fw->session_watchdog_trips);
        transmit(fw, FW_MSG_HEARTBEAT_REPLY, p, sizeof p);
        break;
    }
    case FW_MSG_STOP:
        off(fw);
        fw->stats.stops++;
        ack(fw, f->seq, f->type, FW_RESULT_OK);
        fw->session = false;
        break;
    case FW_MSG_CONFIG:
        ack(fw, f->seq, f->type, configure(fw, f->payload[0], fw_get_i32(f->payload + 1)));
        break;
    default:
        break; /* the decoder lets only host-to-limb types of version 1 through */
    }
}

/* -- telemetry --------------------------------------------------------------------------- */

static void send_telemetry(fw_core *fw, const fw_sample *s, uint8_t extra) {
    uint8_t flags = (uint8_t)(fw->flags | extra);
    if (fw->mode == FW_PWM) {
        flags |= FW_FLAG_PWM_MODE;
    } else if (fw->mode == FW_REFERENCE) {
        flags |= FW_FLAG_REFERENCE_MODE;
    }
    if (fw->rx_error_pending) {
        flags |= FW_FLAG_RX_ERROR;
        fw->rx_error_pending = false;
    }
    int16_t yaw = s->yaw, pitch = s->pitch;
    if (yaw == FW_ANGLE_INVALID || pitch == FW_ANGLE_INVALID) {
        flags |= FW_FLAG_SENSOR_FAULT;
        yaw = pitch = FW_ANGLE_INVALID;
    }
    uint8_t p[13];
    fw_put_u32(p, s->time_us);
    fw_put_u16(p + 4, (uint16_t)yaw);
    fw_put_u16(p + 6, (uint16_t)pitch);
    fw_put_u16(p + 8, (uint16_t)fw->applied[0]);
    fw_put_u16(p + 10, (uint16_t)fw->applied[1]);
    p[12] = flags;
    transmit(fw, FW_MSG_TELEMETRY, p, sizeof p);
    fw->last_telemetry_ms = fw->now_ms;
}

static void stream_telemetry(fw_core *fw) {
    fw_sample sample;
    bool fresh = fw->board->read_sensor(fw->board->context, &sample);
    if (!fresh && fw->pending_fresh) {
        sample = fw->last_sample;
        fresh = true;
    }
    fw->pending_fresh = false;
    if (fresh) {
        fw->last_sample = sample;
        if (sample.yaw == FW_ANGLE_INVALID || sample.pitch == FW_ANGLE_INVALID) {
            fw->stats.sensor_faults++;
        }
        if (fw->mode == FW_REFERENCE && fw->controller_running) {
            firmware_control(fw, &sample);
        }
    }
    uint32_t rate = (uint32_t)fw->config[FW_PARAM_TELEMETRY_HZ];
    if (rate > fw->board->sensor_hz) {
        rate = fw->board->sensor_hz;
    }
    if (fresh) {
        fw->decimate++;
        if ((uint32_t)fw->decimate * rate < fw->board->sensor_hz) {
            return;
        }
        fw->decimate = 0;
        send_telemetry(fw, &sample, 0);
    } else if ((uint64_t)elapsed(fw->now_ms, fw->last_telemetry_ms) * rate >= 2000u) {
        /* Nothing new for two periods: say so, repeating the last sample and its time. */
        send_telemetry(fw, &fw->last_sample, FW_FLAG_STALE);
    }
}

/* -- the API ----------------------------------------------------------------------------- */

void fw_init(fw_core *fw, const fw_board *board) {
    memset(fw, 0, sizeof *fw);
    fw->board = board;
    fw_decoder_init(&fw->decoder, true);
    fw->config[FW_PARAM_WATCHDOG_MS] = 500;
    fw->config[FW_PARAM_TELEMETRY_HZ] = board->sensor_hz;
    fw->config[FW_PARAM_MAX_DUTY] = FW_DUTY_FULL_SCALE;
    fw->config[FW_PARAM_CONTROL_KP_MILLI] = KP_DEFAULT;
    fw->config[FW_PARAM_CONTROL_KI_MILLI] = KI_DEFAULT;
    fw->config[FW_PARAM_SESSION_TIMEOUT_MS] = 3000;
#ifndef FW_NO_CONTROLLER
    fw->control_available = (uint32_t)board->sensor_hz * 1000u == DAQ_CONTROLLER_RATE_MILLIHZ;
#endif
    fw->now_ms = board->millis(board->context);
    fw->last_command_ms = fw->last_rx_ms = fw->last_telemetry_ms = fw->now_ms;
    fw->last_sample.yaw = fw->last_sample.pitch = FW_ANGLE_INVALID;
    thermal_init(&fw->thermal, fw->now_ms);
    static const int16_t zero[2] = {0, 0};
    set_coils(fw, zero); /* whatever the PWM peripheral did at reset, the coils start off */
}

void fw_rx(fw_core *fw, const uint8_t *data, size_t length) {
    advance_time(fw);
    fw->stats.rx_bytes += (uint32_t)length;
    for (size_t i = 0; i < length; i++) {
        fw_frame frame;
        fw_bad_kind bad = FW_BAD_COBS;
        switch (fw_decoder_feed(&fw->decoder, data[i], &frame, &bad)) {
        case FW_DECODE_FRAME:
            fw->stats.rx_frames++;
            handle(fw, &frame);
            break;
        case FW_DECODE_BAD:
            fw->stats.rx_bad_frames++;
            fw->stats.rx_bad[bad]++;
            fw->session_bad_frames = saturating(fw->session_bad_frames);
            fw->rx_error_pending = true;
            break;
        default:
            break;
        }
    }
}

void fw_poll(fw_core *fw) {
    advance_time(fw);
    if (fw->session) {
        stream_telemetry(fw);
    }
}

void fw_disconnected(fw_core *fw) {
    advance_time(fw);
    off(fw);
    fw->session = false;
}

const fw_stats *fw_get_stats(const fw_core *fw) { return &fw->stats; }

uint8_t fw_capabilities(const fw_core *fw) {
    return (uint8_t)(FW_CAP_PWM | (fw->control_available ? FW_CAP_REFERENCE : 0));
}

bool fw_in_session(const fw_core *fw) { return fw->session; }

fw_mode fw_get_mode(const fw_core *fw) { return fw->mode; }

void fw_get_applied(const fw_core *fw, int16_t applied[2]) {
    applied[0] = fw->applied[0];
    applied[1] = fw->applied[1];
}

uint32_t fw_last_control_step(const fw_core *fw, fw_control_step *step) {
    *step = fw->last_step;
    return fw->control_steps;
}

size_t fw_core_size(void) { return sizeof(fw_core); }
