/*
 * The decoder's million-frame fuzz, and the core under random input; run under
 * AddressSanitizer and UBSan (CMake's FW_SANITIZE). A plain seeded random driver, so the
 * counts are exact and the same on every run:
 *
 *   fw_fuzz [FRAMES [SEED]]
 *
 * Frames are drawn as: intact (any type, either direction, any seq and payload; each must
 * decode to exactly itself in its own direction and be refused as wrong-direction in the
 * other), damaged (one byte, never the delimiter, replaced by another non-zero byte: each
 * must be exactly one bad frame), truncated or overlong, and random bytes (every 0x00 must
 * end exactly one chunk: good + bad + empty = zeros). Then the core is fed a random mix of
 * valid host frames, damaged ones and noise on a random clock, and must keep its duties:
 * duties within MAX_DUTY, coils off outside a session and within the watchdog.
 */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "daq_fw.h"
#include "fake_board.h"

static uint64_t rng_state;

static uint64_t next(void) { /* xorshift64* */
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return rng_state * 2685821657736338717ull;
}

static uint32_t below(uint32_t n) { return (uint32_t)(next() >> 32) % n; }

static const uint8_t TYPES[] = {FW_MSG_HELLO, FW_MSG_PWM, FW_MSG_REFERENCE, FW_MSG_HEARTBEAT,
                                FW_MSG_STOP, FW_MSG_CONFIG, FW_MSG_HELLO_REPLY,
                                FW_MSG_TELEMETRY, FW_MSG_ACK, FW_MSG_HEARTBEAT_REPLY};

typedef struct {
    uint64_t good, bad, empty;
} tally;

static int feed(fw_decoder *d, const uint8_t *data, size_t n, tally *t, fw_frame *last,
                fw_bad_kind *kind) {
    int frames = 0;
    for (size_t i = 0; i < n; i++) {
        switch (fw_decoder_feed(d, data[i], last, kind)) {
        case FW_DECODE_FRAME:
            t->good++;
            frames++;
            break;
        case FW_DECODE_BAD: t->bad++; break;
        case FW_DECODE_EMPTY: t->empty++; break;
        default: break;
        }
    }
    return frames;
}

static size_t random_frame(uint8_t *type, uint16_t *seq, uint8_t *payload, uint8_t *wire) {
    *type = TYPES[below(sizeof TYPES)];
    *seq = (uint16_t)next();
    int n = fw_payload_length(*type);
    for (int i = 0; i < n; i++) {
        payload[i] = below(4) == 0 ? 0 : (uint8_t)next(); /* plenty of zeros to stuff */
    }
    return fw_frame_encode(*type, *seq, payload, (size_t)n, wire);
}

static int fuzz_decoder(uint64_t frames) {
    uint64_t intact = 0, intact_ok = 0, damaged = 0, damaged_ok = 0, cut = 0, cut_ok = 0;
    uint64_t noise_chunks = 0, noise_zeros = 0, noise_accounted = 0, noise_frames = 0;
    uint64_t failures = 0;
    fw_decoder host, limb;
    fw_decoder_init(&host, false);
    fw_decoder_init(&limb, true);
    for (uint64_t k = 0; k < frames; k++) {
        uint8_t type, payload[16], wire[FW_MAX_WIRE + 8];
        uint16_t seq;
        size_t w = random_frame(&type, &seq, payload, wire);
        fw_decoder *own = type < 0x80 ? &limb : &host, *other = type < 0x80 ? &host : &limb;
        uint32_t kind = below(100);
        tally t = {0, 0, 0}, u = {0, 0, 0};
        fw_frame f;
        fw_bad_kind bad = FW_BAD_COBS;
        if (kind < 50) {
            intact++;
            int got = feed(own, wire, w, &t, &f, &bad);
            int other_got = feed(other, wire, w, &u, &f, &bad);
            int n = fw_payload_length(type);
            if (got == 1 && t.bad == 0 && other_got == 0 && u.bad == 1 &&
                bad == FW_BAD_WRONG_DIRECTION) {
                feed(own, wire, w, &t, &f, &bad);
                if (f.type == type && f.seq == seq && f.length == n &&
                    memcmp(f.payload, payload, (size_t)n) == 0) {
                    intact_ok++;
                }
            }
        } else if (kind < 80) {
            damaged++;
            size_t at = below((uint32_t)(w - 1));
            uint8_t value = (uint8_t)(1 + below(254));
            if (value >= wire[at]) {
                value++; /* any non-zero byte but the one there */
            }
            if (value == 0) {
                value = 1;
            }
            if (value == wire[at]) {
                value = (uint8_t)(wire[at] == 1 ? 2 : 1);
            }
            wire[at] = value;
            if (feed(own, wire, w, &t, &f, &bad) == 0 && t.bad == 1) {
                damaged_ok++;
            }
        } else if (kind < 90) {
            cut++; /* a frame cut short, or run on past 65 bytes, then a delimiter */
            size_t keep = below((uint32_t)(w - 1));
            wire[keep] = 0;
            if (below(2) == 0) {
                uint8_t longer[FW_MAX_ENCODED + 40];
                memset(longer, 0x55, sizeof longer);
                longer[sizeof longer - 1] = 0;
                if (feed(own, longer, sizeof longer, &t, &f, &bad) == 0 && t.bad == 1 &&
                    bad == FW_BAD_OVERLONG) {
                    cut_ok++;
                }
            } else if (feed(own, wire, keep + 1, &t, &f, &bad) == 0 && t.bad + t.empty == 1) {
                cut_ok++;
            }
        } else {
            uint8_t noise[96];
            size_t n = below(sizeof noise);
            for (size_t i = 0; i < n; i++) {
                noise[i] = (uint8_t)next();
            }
            noise[n++] = 0;
            uint64_t zeros = 0;
            for (size_t i = 0; i < n; i++) {
                zeros += noise[i] == 0;
            }
            noise_chunks++;
            noise_zeros += zeros;
            feed(own, noise, n, &t, &f, &bad);
            noise_frames += t.good;
            noise_accounted += t.good + t.bad + t.empty;
        }
    }
    failures = (intact - intact_ok) + (damaged - damaged_ok) + (cut - cut_ok) +
               (noise_zeros - noise_accounted);
    printf("decoder: %" PRIu64 " frames: intact %" PRIu64 " (decoded exactly %" PRIu64
           "), damaged %" PRIu64 " (each one bad frame: %" PRIu64 "), cut or overlong %" PRIu64
           " (refused %" PRIu64 "), noise bursts %" PRIu64 " (%" PRIu64 " delimiters, %" PRIu64
           " accounted, %" PRIu64 " chance frames)\n",
           frames, intact, intact_ok, damaged, damaged_ok, cut, cut_ok, noise_chunks,
           noise_zeros, noise_accounted, noise_frames);
    return failures == 0 ? 0 : 1;
}

static int fuzz_core(uint64_t frames) {
    fake_board b;
    fw_board board = fake_make(&b);
    static fw_core fw;
    fw_init(&fw, &board);
    uint64_t over_limit = 0, outside = 0, stale = 0;
    uint16_t seq = 0;
    for (uint64_t k = 0; k < frames; k++) {
        uint8_t type = TYPES[below(6)], payload[16], wire[FW_MAX_WIRE];
        int n = fw_payload_length(type);
        for (int i = 0; i < n; i++) {
            payload[i] = (uint8_t)next();
        }
        if (type == FW_MSG_HELLO && below(4)) {
            payload[0] = 1;
        }
        if (type == FW_MSG_CONFIG && below(2)) {
            payload[0] = (uint8_t)(1 + below(6));
            fw_put_u32(payload + 1, below(12000));
        }
        seq = (uint16_t)(below(8) == 0 ? next() : (uint32_t)seq + 1);
        size_t w = fw_frame_encode(type, seq, payload, (size_t)n, wire);
        if (below(10) == 0) {
            wire[below((uint32_t)(w - 1))] ^= (uint8_t)(1 + below(255));
        }
        size_t start = 0;
        while (start < w) { /* in random pieces */
            size_t piece = 1 + below((uint32_t)(w - start));
            fw_rx(&fw, wire + start, piece);
            start += piece;
        }
        uint32_t wait = below(20) == 0 ? below(4000) : below(5);
        for (uint32_t ms = 0; ms < wait; ms++) {
            b.ms++;
            if (b.ms % 10 == 0) {
                b.sample.time_us = b.ms * 1000u;
                b.sample.yaw = (int16_t)next();
                b.sample.pitch = below(50) ? (int16_t)(below(6400) - 3200) : FW_ANGLE_INVALID;
                b.fresh = true;
            }
            fw_poll(&fw);
            int16_t limit = (int16_t)fw.config[FW_PARAM_MAX_DUTY];
            bool on = b.pwm[0] != 0 || b.pwm[1] != 0;
            if (b.pwm[0] > limit || b.pwm[0] < -limit || b.pwm[1] > limit || b.pwm[1] < -limit) {
                over_limit++;
            }
            if (on && !fw_in_session(&fw)) {
                outside++;
            }
            if (on && b.ms - fw.last_command_ms > (uint32_t)fw.config[FW_PARAM_WATCHDOG_MS]) {
                stale++;
            }
        }
        b.out_length = 0;
    }
    const fw_stats *s = fw_get_stats(&fw);
    uint64_t violations = over_limit + outside + stale;
    if (violations) {
        printf("core: violations: over MAX_DUTY %" PRIu64 ", on outside a session %" PRIu64
               ", on past the watchdog %" PRIu64 "\n", over_limit, outside, stale);
    }
    printf("core: %" PRIu64 " frames: %" PRIu32 " good, %" PRIu32 " bad, %" PRIu32
           " sessions, %" PRIu32 " commands, %" PRIu32 " watchdog trips, %" PRIu32
           " session timeouts, %" PRIu64 " safety violations\n",
           frames, s->rx_frames, s->rx_bad_frames, s->sessions, s->commands, s->watchdog_trips,
           s->session_timeouts, violations);
    return violations == 0 && s->commands > 0 && s->watchdog_trips > 0 ? 0 : 1;
}

int main(int argc, char **argv) {
    uint64_t frames = argc > 1 ? strtoull(argv[1], NULL, 10) : 1000000;
    rng_state = argc > 2 ? strtoull(argv[2], NULL, 10) : 0x9E3779B97F4A7C15ull;
    if (rng_state == 0) {
        rng_state = 1;
    }
    int failed = fuzz_decoder(frames);
    failed += fuzz_core(frames / 5);
    printf("fuzz: %d passed, %d failed\n", 2 - failed, failed);
    return failed ? 1 : 0;
}
