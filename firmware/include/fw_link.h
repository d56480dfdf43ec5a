/*
 * The daq link protocol's bytes: CRC-16/CCITT-FALSE, COBS and frames
 * (docs/protocol.md §2-§3). No state beyond one frame decoder; usable on its own.
 */
#ifndef DAQ_FW_LINK_H
#define DAQ_FW_LINK_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define FW_PROTOCOL_VERSION 1
#define FW_MAX_BODY 64                    /* longest frame before COBS */
#define FW_MAX_ENCODED (FW_MAX_BODY + 1)  /* longest chunk before its 0x00 */
#define FW_MAX_PAYLOAD (FW_MAX_BODY - 5)
#define FW_MAX_WIRE (FW_MAX_BODY + 2)     /* COBS plus the delimiter */
#define FW_ANGLE_INVALID (-32768)
#define FW_DUTY_FULL_SCALE 10000

/* Message types. */
enum {
    FW_MSG_HELLO = 0x01,
    FW_MSG_PWM = 0x02,
    FW_MSG_REFERENCE = 0x03,
    FW_MSG_HEARTBEAT = 0x04,
    FW_MSG_STOP = 0x05,
    FW_MSG_CONFIG = 0x06,
    FW_MSG_HELLO_REPLY = 0x81,
    FW_MSG_TELEMETRY = 0x82,
    FW_MSG_ACK = 0x83,
    FW_MSG_HEARTBEAT_REPLY = 0x84,
};

/* Why a chunk was not a frame (the host's names in daq.link.framing). */
typedef enum {
    FW_BAD_COBS = 0,
    FW_BAD_SHORT,
    FW_BAD_CRC,
    FW_BAD_OVERLONG,
    FW_BAD_UNKNOWN_TYPE,
    FW_BAD_WRONG_DIRECTION,
    FW_BAD_LENGTH,
    FW_BAD_KINDS
} fw_bad_kind;

/* What a byte fed to the decoder completed. */
typedef enum {
    FW_DECODE_MORE = 0, /* no delimiter yet */
    FW_DECODE_FRAME,    /* a good frame is in *frame */
    FW_DECODE_EMPTY,    /* two 0x00 in a row: not an error */
    FW_DECODE_BAD,      /* a bad frame; its kind is in *bad */
} fw_decode_result;

typedef struct {
    uint8_t type;
    uint16_t seq;
    uint8_t length; /* payload bytes */
    uint8_t payload[FW_MAX_PAYLOAD];
} fw_frame;

typedef struct {
    uint8_t buffer[FW_MAX_ENCODED];
    size_t length;
    bool overlong;
    bool from_host; /* accept host-to-limb types (the firmware's decoder) */
} fw_decoder;

uint16_t fw_crc16(const uint8_t *data, size_t length, uint16_t crc);
/* COBS without the delimiter; returns the encoded length (out holds length + 1 + length/254). */
size_t fw_cobs_encode(const uint8_t *data, size_t length, uint8_t *out);
/* Returns the decoded length, or -1 if the block is not valid COBS. out holds length bytes. */
int fw_cobs_decode(const uint8_t *data, size_t length, uint8_t *out);
/* The payload length of a type, or -1 for a type version 1 does not have. */
int fw_payload_length(uint8_t type);
/* A whole frame on the wire, delimiter included; returns its length (0 if it cannot be). */
size_t fw_frame_encode(uint8_t type, uint16_t seq, const uint8_t *payload, size_t length,
                       uint8_t out[FW_MAX_WIRE]);

void fw_decoder_init(fw_decoder *decoder, bool from_host);
fw_decode_result fw_decoder_feed(fw_decoder *decoder, uint8_t byte, fw_frame *frame,
                                 fw_bad_kind *bad);

/* Little-endian field access. */
static inline void fw_put_u16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static inline void fw_put_u32(uint8_t *p, uint32_t v) {
    fw_put_u16(p, (uint16_t)v);
    fw_put_u16(p + 2, (uint16_t)(v >> 16));
}
static inline uint16_t fw_get_u16(const uint8_t *p) {
    return (uint16_t)(p[0] | (uint16_t)p[1] << 8);
}
static inline uint32_t fw_get_u32(const uint8_t *p) {
    return (uint32_t)fw_get_u16(p) | (uint32_t)fw_get_u16(p + 2) << 16;
}
static inline int16_t fw_get_i16(const uint8_t *p) {
    uint16_t v = fw_get_u16(p);
    return v < 0x8000u ? (int16_t)v : (int16_t)((int32_t)v - 0x10000);
}
static inline int32_t fw_get_i32(const uint8_t *p) {
    uint32_t v = fw_get_u32(p);
    return v < 0x80000000u ? (int32_t)v : (int32_t)((int64_t)v - 0x100000000LL);
}

#ifdef __cplusplus
}
#endif

#endif
