/* C unit tests of the firmware core. Ends with "N passed, N failed". */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "daq_fw.h"
#include "fake_board.h"

static int passed, failed;
static const char *current;

#define CHECK(cond)                                                                        \
    do {                                                                                   \
        if (!(cond)) {                                                                     \
            fprintf(stderr, "FAIL %s:%d in %s: %s\n", __FILE__, __LINE__, current, #cond); \
            ok = false;                                                                    \
        }                                                                                  \
    } while (0)

#define TEST(name) static bool name(bool ok)
#define RUN(name)                                                                          \
    do {                                                                                   \
        current = #name;                                                                   \
        if (name(true)) {                                                                  \
            passed++;                                                                      \
        } else {                                                                           \
            failed++;                                                                      \
        }                                                                                  \
    } while (0)

static size_t hex(const char *text, uint8_t *out) {
    size_t n = 0;
    unsigned value;
    int used;
    while (sscanf(text, " %2x%n", &value, &used) == 1) {
        out[n++] = (uint8_t)value;
        text += used;
    }
    return n;
}

/* -- the link ------------------------------------------------------------------------------ */

TEST(crc_check_value) {
    CHECK(fw_crc16((const uint8_t *)"123456789", 9, 0xFFFF) == 0x29B1);
    return ok;
}

TEST(cobs_examples_and_long_blocks) {
    uint8_t data[600], enc[610], dec[610];
    const struct {
        const char *plain, *coded;
    } cases[] = {{"00", "01 01"}, {"00 00", "01 01 01"}, {"11 22 00 33", "03 11 22 02 33"},
                 {"11 22 33 44", "05 11 22 33 44"}, {"11 00 00 00", "02 11 01 01 01"}};
    for (size_t k = 0; k < sizeof cases / sizeof cases[0]; k++) {
        uint8_t plain[8], coded[8];
        size_t np = hex(cases[k].plain, plain), nc = hex(cases[k].coded, coded);
        CHECK(fw_cobs_encode(plain, np, enc) == nc && memcmp(enc, coded, nc) == 0);
        CHECK(fw_cobs_decode(coded, nc, dec) == (int)np && memcmp(dec, plain, np) == 0);
    }
    for (size_t length = 250; length < 520; length++) {
        for (size_t i = 0; i < length; i++) {
            data[i] = (uint8_t)(i % 7 == 3 && length % 2 ? 0 : 1 + i % 255);
        }
        size_t n = fw_cobs_encode(data, length, enc);
        CHECK(memchr(enc, 0, n) == NULL);
        CHECK(fw_cobs_decode(enc, n, dec) == (int)length && memcmp(dec, data, length) == 0);
    }
    uint8_t bad1[] = {0x05, 0x11}, bad2[] = {0x02, 0x00}, bad3[] = {0x00};
    CHECK(fw_cobs_decode(bad1, sizeof bad1, dec) < 0);
    CHECK(fw_cobs_decode(bad2, sizeof bad2, dec) < 0);
    CHECK(fw_cobs_decode(bad3, sizeof bad3, dec) < 0);
    CHECK(fw_cobs_decode(bad3, 0, dec) < 0);
    return ok;
}

/* docs/protocol.md §7, encoded here and compared byte for byte. */
TEST(document_vectors_encode) {
    uint8_t wire[FW_MAX_WIRE], want[FW_MAX_WIRE], p[16];
    size_t n;
    n = hex("88 13 3c f6", p);
    CHECK(fw_frame_encode(FW_MSG_PWM, 3, p, n, wire) == hex("03 02 03 07 88 13 3c f6 24 d2 00", want));
    CHECK(memcmp(wire, want, 11) == 0);
    n = hex("70 0a 17 00 51 01 98 ff 88 13 3c f6 02", p);
    size_t w = hex("03 82 04 04 70 0a 17 0c 51 01 98 ff 88 13 3c f6 02 4e cb 00", want);
    CHECK(fw_frame_encode(FW_MSG_TELEMETRY, 4, p, n, wire) == w && w == 20);
    CHECK(memcmp(wire, want, w) == 0);
    n = hex("f0 ff ff ff 00 00 00 00 10 27 f0 d8 12", p);
    w = hex("08 82 ff ff f0 ff ff ff 01 01 01 08 10 27 f0 d8 12 16 7e 00", want);
    CHECK(fw_frame_encode(FW_MSG_TELEMETRY, 65535, p, n, wire) == w);
    CHECK(memcmp(wire, want, w) == 0);
    w = hex("03 05 05 03 99 d8 00", want);
    CHECK(fw_frame_encode(FW_MSG_STOP, 5, NULL, 0, wire) == w && memcmp(wire, want, w) == 0);
    return ok;
}

static int feed_all(fw_decoder *d, const uint8_t *data, size_t n, fw_frame *last, int *bad,
                    fw_bad_kind *kinds) {
    int frames = 0;
    for (size_t i = 0; i < n; i++) {
        fw_bad_kind kind;
        fw_decode_result r = fw_decoder_feed(d, data[i], last, &kind);
        if (r == FW_DECODE_FRAME) {
            frames++;
        } else if (r == FW_DECODE_BAD) {
            if (kinds) {
                kinds[*bad] = kind;
            }
            (*bad)++;
        }
    }
    return frames;
}

TEST(bad_frames_are_told_apart) {
    uint8_t stream[512];
    size_t n = 0;
    n += hex("05 11 00  03 82 01 00", stream + n); /* COBS past the end; too short */
    uint8_t body[32], good_p[13] = {1, 0, 0, 0, 2, 0, 3, 0, 4, 0, 5, 0, 0};
    uint8_t wire[FW_MAX_WIRE];
    size_t w = fw_frame_encode(FW_MSG_TELEMETRY, 9, good_p, 13, wire);
    int len = fw_cobs_decode(wire, w - 1, body);
    body[len - 1] ^= 1; /* the CRC off by a bit */
    n += fw_cobs_encode(body, (size_t)len, stream + n);
    stream[n++] = 0;
    for (int i = 0; i < FW_MAX_ENCODED + 5; i++) {
        stream[n++] = 7; /* overlong */
    }
    stream[n++] = 0;
    uint8_t pwm[4] = {1, 0, 2, 0};
    n += fw_frame_encode(FW_MSG_PWM, 3, pwm, 4, stream + n); /* the other direction */
    uint8_t unknown[] = {0x9f, 0x01, 0x00, 0, 0}, shortpl[] = {0x82, 1, 0, 1, 2, 0, 0};
    fw_put_u16(unknown + 3, fw_crc16(unknown, 3, 0xFFFF));
    fw_put_u16(shortpl + 5, fw_crc16(shortpl, 5, 0xFFFF));
    n += fw_cobs_encode(unknown, sizeof unknown, stream + n);
    stream[n++] = 0;
    n += fw_cobs_encode(shortpl, sizeof shortpl, stream + n);
    stream[n++] = 0;
    memcpy(stream + n, wire, w);
    n += w;
    fw_decoder d;
    fw_decoder_init(&d, false);
    fw_frame f;
    int bad = 0;
    fw_bad_kind kinds[16];
    CHECK(feed_all(&d, stream, n, &f, &bad, kinds) == 1);
    CHECK(f.type == FW_MSG_TELEMETRY && f.seq == 9 && f.length == 13);
    fw_bad_kind want[] = {FW_BAD_COBS,     FW_BAD_SHORT,           FW_BAD_CRC,
                          FW_BAD_OVERLONG, FW_BAD_WRONG_DIRECTION, FW_BAD_UNKNOWN_TYPE,
                          FW_BAD_LENGTH};
    CHECK(bad == 7);
    for (int k = 0; k < 7 && k < bad; k++) {
        CHECK(kinds[k] == want[k]);
    }
    return ok;
}

TEST(every_single_byte_error_is_caught) {
    const uint8_t types[] = {FW_MSG_HELLO, FW_MSG_PWM, FW_MSG_REFERENCE, FW_MSG_HEARTBEAT,
                             FW_MSG_STOP, FW_MSG_CONFIG, FW_MSG_HELLO_REPLY, FW_MSG_TELEMETRY,
                             FW_MSG_ACK, FW_MSG_HEARTBEAT_REPLY};
    const uint16_t seqs[] = {0, 255, 65535};
    for (size_t t = 0; t < sizeof types; t++) {
        for (size_t s = 0; s < 3; s++) {
            uint8_t payload[16], wire[FW_MAX_WIRE], damaged[FW_MAX_WIRE];
            int length = fw_payload_length(types[t]);
            for (int i = 0; i < length; i++) {
                payload[i] = (uint8_t)((size_t)i * 37 + t * 11); /* zeros included */
            }
            size_t w = fw_frame_encode(types[t], seqs[s], payload, (size_t)length, wire);
            for (size_t at = 0; at + 1 < w; at++) {
                for (int value = 1; value < 256; value++) {
                    if (value == wire[at]) {
                        continue;
                    }
                    memcpy(damaged, wire, w);
                    damaged[at] = (uint8_t)value;
                    fw_decoder d;
                    fw_decoder_init(&d, types[t] < 0x80);
                    fw_frame f;
                    int bad = 0;
                    int frames = feed_all(&d, damaged, w, &f, &bad, NULL);
                    if (frames != 0 || bad != 1) {
                        CHECK(frames == 0 && bad == 1);
                        return ok;
                    }
                }
            }
        }
    }
    return ok;
}

/* -- the core, against the fake board ---------------------------------------------------- */

typedef struct {
    fake_board board_state;
    fw_board board;
    fw_core fw;
    uint16_t seq;
    fw_decoder from_limb;
    size_t read_at;
} rig;

static void rig_init(rig *r) {
    memset(r, 0, sizeof *r);
    r->board = fake_make(&r->board_state);
    r->board_state.ms = 1000;
    fw_init(&r->fw, &r->board);
    fw_decoder_init(&r->from_limb, false);
}

static uint16_t rig_send(rig *r, uint8_t type, const uint8_t *payload, size_t n) {
    uint8_t wire[FW_MAX_WIRE];
    uint16_t seq = r->seq++;
    size_t w = fw_frame_encode(type, seq, payload, n, wire);
    fw_rx(&r->fw, wire, w);
    return seq;
}

static void rig_pwm(rig *r, int16_t u1, int16_t u2) {
    uint8_t p[4];
    fw_put_u16(p, (uint16_t)u1);
    fw_put_u16(p + 2, (uint16_t)u2);
    rig_send(r, FW_MSG_PWM, p, 4);
}

static uint16_t rig_config(rig *r, uint8_t param, int32_t value) {
    uint8_t p[5] = {param};
    fw_put_u32(p + 1, (uint32_t)value);
    return rig_send(r, FW_MSG_CONFIG, p, 5);
}

/* Let ms milliseconds pass, a fresh sample every 10 ms. */
static void rig_run(rig *r, uint32_t ms) {
    for (uint32_t k = 0; k < ms; k++) {
        r->board_state.ms++;
        if (r->board_state.ms % 10 == 0) {
            r->board_state.sample.time_us = r->board_state.ms * 1000u;
            r->board_state.fresh = true;
        }
        fw_poll(&r->fw);
    }
}

/* The next frame the limb sent, or false. */
static bool rig_next(rig *r, fw_frame *f) {
    while (r->read_at < r->board_state.out_length) {
        fw_bad_kind bad;
        if (fw_decoder_feed(&r->from_limb, r->board_state.out[r->read_at++], f, &bad) ==
            FW_DECODE_FRAME) {
            return true;
        }
    }
    return false;
}

/* The last frame of a type since the last look, and how many there were. */
static int rig_last(rig *r, uint8_t type, fw_frame *last) {
    fw_frame f;
    int n = 0;
    while (rig_next(r, &f)) {
        if (f.type == type) {
            *last = f;
            n++;
        }
    }
    return n;
}

TEST(hello_reply_is_the_document_vector) {
    rig r;
    rig_init(&r);
    uint8_t v = 1;
    rig_send(&r, FW_MSG_HELLO, &v, 1);
    uint8_t want[32];
#ifndef FW_NO_CONTROLLER
    size_t n = hex("02 81 01 03 01 01 03 03 64 05 f4 01 8b c8 00", want);
#else /* the same reply without the REFERENCE capability */
    size_t n = hex("02 81 01 03 01 01 03 01 64 05 f4 01 08 8c 00", want);
#endif
    CHECK(r.board_state.out_length == n && memcmp(r.board_state.out, want, n) == 0);
    CHECK(fw_in_session(&r.fw));
    /* then CONFIG(WATCHDOG_MS, 250) is acknowledged as the document shows */
    uint8_t p[5];
    hex("01 fa 00 00 00", p);
    rig_send(&r, FW_MSG_CONFIG, p, 5);
    size_t m = hex("03 83 01 02 01 02 06 03 07 1b 00", want);
    CHECK(r.board_state.out_length == n + m && memcmp(r.board_state.out + n, want, m) == 0);
    return ok;
}

TEST(other_versions_and_commands_before_hello_are_refused) {
    rig r;
    rig_init(&r);
    r.seq = 9;
    rig_pwm(&r, 10000, 0);
    uint8_t want[16];
    size_t n = hex("02 83 01 02 09 05 02 05 05 47 00", want); /* ack-not-in-session */
    CHECK(r.board_state.out_length == n && memcmp(r.board_state.out, want, n) == 0);
    CHECK(r.board_state.pwm[0] == 0);
    uint8_t v = 2;
    rig_send(&r, FW_MSG_HELLO, &v, 1);
    fw_frame f;
    CHECK(rig_last(&r, FW_MSG_HELLO_REPLY, &f) == 1 && f.payload[0] == 1);
    CHECK(!fw_in_session(&r.fw));
    rig_run(&r, 100);
    CHECK(rig_last(&r, FW_MSG_TELEMETRY, &f) == 0);
    return ok;
}

static void rig_hello(rig *r) {
    uint8_t v = 1;
    rig_send(r, FW_MSG_HELLO, &v, 1);
}

TEST(pwm_is_applied_clipped_and_reported) {
    rig r;
    rig_init(&r);
    rig_hello(&r);
    rig_pwm(&r, 5000, -2500);
    CHECK(r.board_state.pwm[0] == 5000 && r.board_state.pwm[1] == -2500);
    rig_run(&r, 30);
    fw_frame f;
    CHECK(rig_last(&r, FW_MSG_TELEMETRY, &f) == 3);
    CHECK(fw_get_i16(f.payload + 8) == 5000 && fw_get_i16(f.payload + 10) == -2500);
    CHECK(f.payload[12] == FW_FLAG_PWM_MODE);
    rig_config(&r, FW_PARAM_MAX_DUTY, 5000);
    rig_pwm(&r, 9000, -100);
    rig_run(&r, 10);
    CHECK(rig_last(&r, FW_MSG_TELEMETRY, &f) == 1);
    CHECK(fw_get_i16(f.payload + 8) == 5000 && fw_get_i16(f.payload + 10) == -100);
    CHECK(f.payload[12] == (FW_FLAG_PWM_MODE | FW_FLAG_DUTY_LIMITED));
    return ok;
}

TEST(watchdog_switches_off_and_heartbeats_do_not_feed_it) {
    rig r;
    rig_init(&r);
    rig_hello(&r);
    rig_config(&r, FW_PARAM_WATCHDOG_MS, 100);
    for (int k = 0; k < 5; k++) {
        rig_pwm(&r, 8000, 8000);
        rig_run(&r, 50);
    }
    CHECK(r.board_state.pwm[0] == 8000 && fw_get_stats(&r.fw)->watchdog_trips == 0);
    for (int k = 0; k < 4; k++) {
        rig_send(&r, FW_MSG_HEARTBEAT, NULL, 0);
        rig_run(&r, 50);
    }
    CHECK(r.board_state.pwm[0] == 0 && r.board_state.pwm[1] == 0);
    CHECK(fw_get_stats(&r.fw)->watchdog_trips == 1 && fw_in_session(&r.fw));
    fw_frame f;
    CHECK(rig_last(&r, FW_MSG_TELEMETRY, &f) > 0 && f.payload[12] == FW_FLAG_WATCHDOG);
    rig_send(&r, FW_MSG_HEARTBEAT, NULL, 0);
    CHECK(rig_last(&r, FW_MSG_HEARTBEAT_REPLY, &f) == 1 && fw_get_u16(f.payload + 8) == 1);
    rig_pwm(&r, 1000, 0); /* the next command clears the flag */
    rig_run(&r, 10);
    CHECK(rig_last(&r, FW_MSG_TELEMETRY, &f) == 1 && f.payload[12] == FW_FLAG_PWM_MODE);
    return ok;
}

TEST(stop_and_disconnect_and_session_timeout_switch_off) {
    rig r;
    rig_init(&r);
    rig_hello(&r);
    rig_pwm(&r, 5000, 5000);
    rig_run(&r, 20);
    uint16_t seq = rig_send(&r, FW_MSG_STOP, NULL, 0);
    fw_frame f;
    CHECK(rig_last(&r, FW_MSG_ACK, &f) == 1 && fw_get_u16(f.payload) == seq && f.payload[3] == 0);
    CHECK(r.board_state.pwm[0] == 0 && !fw_in_session(&r.fw));
    rig_run(&r, 100);
    CHECK(rig_last(&r, FW_MSG_TELEMETRY, &f) == 0);

    rig_hello(&r);
    rig_pwm(&r, 5000, 5000);
    fw_disconnected(&r.fw);
    CHECK(r.board_state.pwm[0] == 0 && !fw_in_session(&r.fw));

    rig_hello(&r);
    rig_config(&r, FW_PARAM_SESSION_TIMEOUT_MS, 300);
    rig_config(&r, FW_PARAM_WATCHDOG_MS, 10000);
    rig_pwm(&r, 5000, 0);
    rig_run(&r, 500);
    CHECK(r.board_state.pwm[0] == 0 && !fw_in_session(&r.fw));
    CHECK(fw_get_stats(&r.fw)->session_timeouts == 1);
    return ok;
}

TEST(config_is_checked_and_gains_are_the_exported_ones) {
    rig r;
    rig_init(&r);
    rig_hello(&r);
    fw_frame f;
    rig_config(&r, FW_PARAM_WATCHDOG_MS, 5);
    CHECK(rig_last(&r, FW_MSG_ACK, &f) == 1 && f.payload[3] == FW_RESULT_BAD_VALUE);
    rig_config(&r, 0x7F, 1);
    CHECK(rig_last(&r, FW_MSG_ACK, &f) == 1 && f.payload[3] == FW_RESULT_UNKNOWN_PARAM);
    rig_config(&r, FW_PARAM_CONTROL_KP_MILLI, 2000);
    CHECK(rig_last(&r, FW_MSG_ACK, &f) == 1 && f.payload[3] == FW_RESULT_OK);
#ifndef FW_NO_CONTROLLER
    rig_config(&r, FW_PARAM_CONTROL_KP_MILLI, 500); /* not the gain built in */
    CHECK(rig_last(&r, FW_MSG_ACK, &f) == 1 && f.payload[3] == FW_RESULT_BAD_VALUE);
#endif
    rig_config(&r, FW_PARAM_TELEMETRY_HZ, 20);
    rig_run(&r, 1000);
    CHECK(rig_last(&r, FW_MSG_TELEMETRY, &f) == 20);
    return ok;
}

TEST(old_or_repeated_commands_never_override_newer_ones) {
    rig r;
    rig_init(&r);
    rig_hello(&r);
    r.seq = 10;
    rig_pwm(&r, 5000, 0);
    r.seq = 9;
    rig_pwm(&r, 9000, 0);
    r.seq = 10;
    rig_pwm(&r, 9000, 0);
    CHECK(r.board_state.pwm[0] == 5000);
    r.seq = 10 + 0x8000; /* half the sequence space ahead is behind */
    rig_pwm(&r, 9000, 0);
    CHECK(r.board_state.pwm[0] == 5000);
    return ok;
}

TEST(bad_frames_are_counted_flagged_and_reported) {
    rig r;
    rig_init(&r);
    rig_hello(&r);
    uint8_t junk[100];
    size_t n = hex("05 01 02 00", junk);
    memset(junk + n, 0x13, 90);
    junk[n + 90] = 0;
    fw_rx(&r.fw, junk, n + 91);
    rig_run(&r, 20);
    fw_frame f;
    CHECK(rig_next(&r, &f) && f.type == FW_MSG_HELLO_REPLY);
    CHECK(rig_next(&r, &f) && f.type == FW_MSG_TELEMETRY && (f.payload[12] & FW_FLAG_RX_ERROR));
    CHECK(rig_next(&r, &f) && f.type == FW_MSG_TELEMETRY && !(f.payload[12] & FW_FLAG_RX_ERROR));
    rig_send(&r, FW_MSG_HEARTBEAT, NULL, 0);
    CHECK(rig_last(&r, FW_MSG_HEARTBEAT_REPLY, &f) == 1 && fw_get_u16(f.payload + 6) == 2);
    CHECK(fw_get_stats(&r.fw)->rx_bad[FW_BAD_COBS] == 1);
    CHECK(fw_get_stats(&r.fw)->rx_bad[FW_BAD_OVERLONG] == 1);
    rig_hello(&r); /* the counters in HEARTBEAT_REPLY are this session's */
    rig_send(&r, FW_MSG_HEARTBEAT, NULL, 0);
    CHECK(rig_last(&r, FW_MSG_HEARTBEAT_REPLY, &f) == 1 && fw_get_u16(f.payload + 6) == 0);
    return ok;
}

TEST(sensor_fault_and_stale_telemetry) {
    rig r;
    rig_init(&r);
    rig_hello(&r);
    r.board_state.sample.yaw = 100;
    r.board_state.sample.pitch = FW_ANGLE_INVALID;
    rig_run(&r, 10);
    fw_frame f;
    CHECK(rig_last(&r, FW_MSG_TELEMETRY, &f) == 1);
    CHECK(f.payload[12] == FW_FLAG_SENSOR_FAULT && fw_get_i16(f.payload + 4) == FW_ANGLE_INVALID);
    r.board_state.sample.pitch = 64;
    rig_run(&r, 10);
    CHECK(rig_last(&r, FW_MSG_TELEMETRY, &f) == 1 && f.payload[12] == 0);
    uint32_t when = fw_get_u32(f.payload);
    for (int k = 0; k < 100; k++) { /* the sensor stops delivering */
        r.board_state.ms++;
        fw_poll(&r.fw);
    }
    int n = 0;
    while (rig_next(&r, &f)) {
        n++;
        CHECK(f.type == FW_MSG_TELEMETRY && f.payload[12] == FW_FLAG_STALE);
        CHECK(fw_get_u32(f.payload) == when && fw_get_i16(f.payload + 6) == 64);
    }
    CHECK(n == 5); /* one every two periods */
    return ok;
}

TEST(thermal_budget_keeps_each_coil_within_its_mean) {
    rig r;
    rig_init(&r);
    rig_hello(&r);
    rig_config(&r, FW_PARAM_WATCHDOG_MS, 10000);
    rig_config(&r, FW_PARAM_SESSION_TIMEOUT_MS, 60000);
    /* Full duty on u1+ and 30 % on u2-, a command every 100 ms, for 60 s. */
    uint64_t energy_u1 = 0, energy_u2 = 0, window[600] = {0};
    bool cut = false;
    for (int k = 0; k < 600; k++) {
        rig_pwm(&r, 10000, -3000);
        uint64_t step = 0;
        for (int ms = 0; ms < 100; ms++) {
            step += (uint64_t)(r.board_state.pwm[0] > 0 ? r.board_state.pwm[0] : 0);
            energy_u2 += (uint64_t)(r.board_state.pwm[1] < 0 ? -r.board_state.pwm[1] : 0);
            rig_run(&r, 1);
        }
        energy_u1 += step;
        window[k] = step;
        if (r.board_state.pwm[0] < 10000) {
            cut = true;
        }
        if (k >= 200) { /* any 20 s stretch: mean duty of u1+ within 0.8 (+ one hold) */
            uint64_t sum = 0;
            for (int j = k - 199; j <= k; j++) {
                sum += window[j];
            }
            CHECK(sum <= (uint64_t)FW_THERMAL_WINDOW_S * 1000u * FW_THERMAL_MAX_MEAN_DUTY +
                             (uint64_t)10000 * 1000);
        }
    }
    CHECK(cut && fw_get_stats(&r.fw)->thermal_cuts > 0);
    /* long-run mean near the budget, not far below it */
    CHECK(energy_u1 > (uint64_t)60000 * 7000 && energy_u1 < (uint64_t)60000 * 8600);
    (void)energy_u2;
    /* the cooler coil (u2-, 30 %) was scaled with it, keeping the direction */
    CHECK(r.board_state.pwm[1] <= 0);
    return ok;
}

TEST(thermal_budget_survives_a_new_session) {
    rig r;
    rig_init(&r);
    rig_hello(&r);
    rig_config(&r, FW_PARAM_WATCHDOG_MS, 10000);
    for (int k = 0; k < 200; k++) { /* 20 s at full duty: the budget is spent */
        rig_pwm(&r, 10000, 0);
        rig_run(&r, 100);
    }
    CHECK(r.board_state.pwm[0] < 10000);
    rig_hello(&r); /* a host reconnecting cannot reset a hot coil's history */
    rig_pwm(&r, 10000, 0);
    CHECK(r.board_state.pwm[0] < 10000);
    fw_frame f;
    rig_run(&r, 10);
    CHECK(rig_last(&r, FW_MSG_TELEMETRY, &f) > 0 && (f.payload[12] & FW_FLAG_DUTY_LIMITED));
    rig_pwm(&r, 0, -10000); /* the other coil of the pair is cold: full duty allowed */
    CHECK(r.board_state.pwm[1] == -10000);
    return ok;
}

TEST(clock_wraparound_keeps_the_watchdog) {
    rig r;
    memset(&r, 0, sizeof r);
    r.board = fake_make(&r.board_state);
    r.board_state.ms = 0xFFFFFFFFu - 150;
    fw_init(&r.fw, &r.board);
    fw_decoder_init(&r.from_limb, false);
    rig_hello(&r);
    rig_config(&r, FW_PARAM_WATCHDOG_MS, 250);
    rig_pwm(&r, 4000, 0);
    rig_run(&r, 200); /* across the wrap */
    CHECK(r.board_state.pwm[0] == 4000);
    rig_run(&r, 60);
    CHECK(r.board_state.pwm[0] == 0 && fw_get_stats(&r.fw)->watchdog_trips == 1);
    return ok;
}

#ifndef FW_NO_CONTROLLER
TEST(reference_mode_runs_the_controller_and_the_watchdog_covers_it) {
    rig r;
    rig_init(&r);
    rig_hello(&r);
    fw_frame f;
    CHECK(fw_capabilities(&r.fw) == (FW_CAP_PWM | FW_CAP_REFERENCE));
    uint8_t p[4];
    fw_put_u16(p, (uint16_t)(20 * 32));
    fw_put_u16(p + 2, (uint16_t)(-15 * 32));
    rig_send(&r, FW_MSG_REFERENCE, p, 4);
    r.board_state.sample.yaw = r.board_state.sample.pitch = 0;
    rig_run(&r, 300);
    CHECK(rig_last(&r, FW_MSG_TELEMETRY, &f) == 30 && (f.payload[12] & FW_FLAG_REFERENCE_MODE));
    CHECK(r.board_state.pwm[0] != 0 || r.board_state.pwm[1] != 0);
    fw_control_step step;
    CHECK(fw_last_control_step(&r.fw, &step) == 30);
    CHECK(step.reference[0] == 20.0 && step.reference[1] == -15.0);
    CHECK(step.applied[0] == r.board_state.pwm[0]);
    fw_put_u16(p, 0x8000);
    uint16_t seq = rig_send(&r, FW_MSG_REFERENCE, p, 4);
    CHECK(rig_last(&r, FW_MSG_ACK, &f) == 1 && fw_get_u16(f.payload) == seq &&
          f.payload[3] == FW_RESULT_BAD_VALUE);
    rig_run(&r, 600);
    CHECK(r.board_state.pwm[0] == 0 && r.board_state.pwm[1] == 0);
    CHECK(fw_get_stats(&r.fw)->watchdog_trips == 1);
    return ok;
}
#endif

TEST(pi_law_and_saturation) {
    /* u_c = C v + D e with D = I, H = I: a step of error 2 saturates to the limit 1. */
    fw_pi_design g = {
        .a = {{1, 0}, {0, 1}}, .b = {{0.5, 0}, {0, 0.5}}, .c = {{1, 0}, {0, 1}},
        .d = {{1, 0}, {0, 1}}, .h = {{0.5, 0}, {0, 0.5}}, .anti_windup = true,
        .saturation = FW_SATURATION_PRESERVE_DIRECTION, .input_limit = 1};
    fw_pi pi;
    fw_pi_start(&pi, &g, 1);
    fw_real r[2] = {2, 1}, y[2] = {0, 0}, u[2];
    fw_pi_compute(&pi, r, y, u);
    CHECK(u[0] == 1 && u[1] == 0.5); /* scaled as a whole: direction kept */
    fw_pi_update(&pi, u);
    /* v = 0 + 0.5 e + 0.5 (u_a - u_c) = 0.5 (2, 1) + 0.5 ((1, 0.5) - (2, 1)) */
    CHECK(pi.state[0] == 0.5 && pi.state[1] == 0.25);
    g.saturation = FW_SATURATION_CLIP;
    fw_pi_start(&pi, &g, 1);
    fw_pi_compute(&pi, r, y, u);
    CHECK(u[0] == 1 && u[1] == 1);
    return ok;
}

int main(void) {
    RUN(crc_check_value);
    RUN(cobs_examples_and_long_blocks);
    RUN(document_vectors_encode);
    RUN(bad_frames_are_told_apart);
    RUN(every_single_byte_error_is_caught);
    RUN(hello_reply_is_the_document_vector);
    RUN(other_versions_and_commands_before_hello_are_refused);
    RUN(pwm_is_applied_clipped_and_reported);
    RUN(watchdog_switches_off_and_heartbeats_do_not_feed_it);
    RUN(stop_and_disconnect_and_session_timeout_switch_off);
    RUN(config_is_checked_and_gains_are_the_exported_ones);
    RUN(old_or_repeated_commands_never_override_newer_ones);
    RUN(bad_frames_are_counted_flagged_and_reported);
    RUN(sensor_fault_and_stale_telemetry);
    RUN(thermal_budget_keeps_each_coil_within_its_mean);
    RUN(thermal_budget_survives_a_new_session);
    RUN(clock_wraparound_keeps_the_watchdog);
#ifndef FW_NO_CONTROLLER
    RUN(reference_mode_runs_the_controller_and_the_watchdog_covers_it);
#endif
    RUN(pi_law_and_saturation);
    printf("%d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
