/* CRC-16/CCITT-FALSE, COBS and frames: docs/protocol.md §2-§3. */
#include "fw_link.h"

#include <string.h>

uint16_t fw_crc16(const uint8_t *data, size_t length, uint16_t crc) {
    for (size_t i = 0; i < length; i++) {
        crc = (uint16_t)(crc ^ (uint16_t)((unsigned)data[i] << 8));
        for (int bit = 0; bit < 8; bit++) {
            unsigned shifted = (unsigned)crc << 1;
            crc = (uint16_t)((crc & 0x8000u) ? shifted ^ 0x1021u : shifted);
        }
    }
    return crc;
}

size_t fw_cobs_encode(const uint8_t *data, size_t length, uint8_t *out) {
    /* The canonical form: a final block of 254 non-zero bytes gets no trailing code byte. */
    size_t code_at = 0, n = 1;
    uint8_t code = 1;
    out[0] = 0;
    for (size_t i = 0; i < length; i++) {
        uint8_t byte = data[i];
        if (byte) {
            out[n++] = byte;
            code++;
        }
        if (byte == 0 || code == 0xFF) {
            out[code_at] = code;
            code = 1;
            code_at = n;
            if (byte == 0 || i + 1 < length) {
                out[n++] = 0;
            }
        }
    }
    if (code_at < n) {
        out[code_at] = code;
    }
    return n;
}

int fw_cobs_decode(const uint8_t *data, size_t length, uint8_t *out) {
    size_t i = 0, n = 0;
    if (length == 0) {
        return -1;
    }
    while (i < length) {
        uint8_t code = data[i];
        if (code == 0 || i + code > length) {
            return -1;
        }
        for (size_t k = i + 1; k < i + code; k++) {
            if (data[k] == 0) {
                return -1;
            }
            out[n++] = data[k];
        }
        i += code;
        if (code != 0xFF && i < length) {
            out[n++] = 0;
        }
    }
    return (int)n;
}

int fw_payload_length(uint8_t type) {
    switch (type) {
    case FW_MSG_HELLO: return 1;
    case FW_MSG_PWM: return 4;
    case FW_MSG_REFERENCE: return 4;
    case FW_MSG_HEARTBEAT: return 0;
    case FW_MSG_STOP: return 0;
    case FW_MSG_CONFIG: return 5;
    case FW_MSG_HELLO_REPLY: return 8;
    case FW_MSG_TELEMETRY: return 13;
    case FW_MSG_ACK: return 4;
    case FW_MSG_HEARTBEAT_REPLY: return 10;
    default: return -1;
    }
}

size_t fw_frame_encode(uint8_t type, uint16_t seq, const uint8_t *payload, size_t length,
                       uint8_t out[FW_MAX_WIRE]) {
    uint8_t body[FW_MAX_BODY];
    if (length > FW_MAX_PAYLOAD) {
        return 0;
    }
    body[0] = type;
    fw_put_u16(body + 1, seq);
    if (length) {
        memcpy(body + 3, payload, length);
    }
    fw_put_u16(body + 3 + length, fw_crc16(body, 3 + length, 0xFFFF));
    size_t n = fw_cobs_encode(body, length + 5, out);
    out[n] = 0;
    return n + 1;
}

void fw_decoder_init(fw_decoder *decoder, bool from_host) {
    decoder->length = 0;
    decoder->overlong = false;
    decoder->from_host = from_host;
}

static fw_decode_result complete(fw_decoder *d, fw_frame *frame, fw_bad_kind *bad) {
    uint8_t body[FW_MAX_ENCODED];
    size_t raw = d->length;
    bool overlong = d->overlong;
    d->length = 0;
    d->overlong = false;
    if (overlong) {
        *bad = FW_BAD_OVERLONG;
        return FW_DECODE_BAD;
    }
    if (raw == 0) {
        return FW_DECODE_EMPTY;
    }
    int n = fw_cobs_decode(d->buffer, raw, body);
    if (n < 0) {
        *bad = FW_BAD_COBS;
        return FW_DECODE_BAD;
    }
    if (n < 5) {
        *bad = FW_BAD_SHORT;
        return FW_DECODE_BAD;
    }
    size_t len = (size_t)n;
    if (fw_crc16(body, len - 2, 0xFFFF) != fw_get_u16(body + len - 2)) {
        *bad = FW_BAD_CRC;
        return FW_DECODE_BAD;
    }
    uint8_t type = body[0];
    int expected = fw_payload_length(type);
    if (expected < 0) {
        *bad = FW_BAD_UNKNOWN_TYPE;
        return FW_DECODE_BAD;
    }
    if ((type < 0x80) != d->from_host) {
        *bad = FW_BAD_WRONG_DIRECTION;
        return FW_DECODE_BAD;
    }
    if ((size_t)expected != len - 5) {
        *bad = FW_BAD_LENGTH;
        return FW_DECODE_BAD;
    }
    frame->type = type;
    frame->seq = fw_get_u16(body + 1);
    frame->length = (uint8_t)expected;
    if (expected) {
        memcpy(frame->payload, body + 3, (size_t)expected);
    }
    return FW_DECODE_FRAME;
}

fw_decode_result fw_decoder_feed(fw_decoder *d, uint8_t byte, fw_frame *frame, fw_bad_kind *bad) {
    if (byte == 0) {
        return complete(d, frame, bad);
    }
    if (!d->overlong) {
        if (d->length < FW_MAX_ENCODED) {
            d->buffer[d->length++] = byte;
        } else {
            d->overlong = true; /* keep discarding until the next 0x00 */
        }
    }
    return FW_DECODE_MORE;
}
