/*
 * dar_proto.c - host <-> myRIO-1900 serial protocol codec (see dar_proto.h).
 * C99, no malloc. Byte order is handled explicitly, so the code is
 * independent of the CPU's endianness and alignment rules.
 */
#include "dar_proto.h"

#include <string.h>

/* ---- CRC ------------------------------------------------------------------ */
uint16_t dar_crc16_update(uint16_t crc, const uint8_t *data, size_t len)
{
    size_t i;
    int b;
    for (i = 0; i < len; ++i) {
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (b = 0; b < 8; ++b) {
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
        }
    }
    return crc;
}

uint16_t dar_crc16(const uint8_t *data, size_t len)
{
    return dar_crc16_update(0xFFFFu, data, len);
}

/* ---- little-endian helpers ------------------------------------------------- */
static void put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

static void put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)(v >> 24);
}

static uint16_t get16(const uint8_t *p)
{
    return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));
}

static uint32_t get32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

/* Two's complement conversions without implementation-defined casts. */
static int16_t to_i16(uint16_t u)
{
    return (u & 0x8000u) ? (int16_t)(-(int32_t)(0xFFFFu - u) - 1) : (int16_t)u;
}

static int32_t to_i32(uint32_t u)
{
    return (u & 0x80000000u) ? (int32_t)(-(int64_t)(0xFFFFFFFFu - u) - 1) : (int32_t)u;
}

/* ---- names, sizes ----------------------------------------------------------- */
const char *dar_err_name(int err)
{
    switch (err) {
    case DAR_OK: return "ok";
    case DAR_E_SHORT: return "short";
    case DAR_E_SYNC: return "sync";
    case DAR_E_LENGTH: return "length";
    case DAR_E_CRC: return "crc";
    case DAR_E_TYPE: return "type";
    case DAR_E_PAYLOAD: return "payload";
    case DAR_E_BUFFER: return "buffer";
    case DAR_E_ARG: return "arg";
    default: return "unknown";
    }
}

const char *dar_type_name(uint8_t type)
{
    switch (type) {
    case DAR_MSG_HELLO: return "HELLO";
    case DAR_MSG_HELLO_ACK: return "HELLO_ACK";
    case DAR_MSG_COMMAND: return "COMMAND";
    case DAR_MSG_STATE: return "STATE";
    case DAR_MSG_HEARTBEAT: return "HEARTBEAT";
    case DAR_MSG_NACK: return "NACK";
    default: return NULL;
    }
}

int dar_payload_size(uint8_t type)
{
    switch (type) {
    case DAR_MSG_HELLO: return (int)DAR_LEN_HELLO;
    case DAR_MSG_HELLO_ACK: return (int)DAR_LEN_HELLO_ACK;
    case DAR_MSG_COMMAND: return (int)DAR_LEN_COMMAND;
    case DAR_MSG_STATE: return (int)DAR_LEN_STATE;
    case DAR_MSG_HEARTBEAT: return (int)DAR_LEN_HEARTBEAT;
    case DAR_MSG_NACK: return (int)DAR_LEN_NACK;
    default: return -1;
    }
}

/* ---- validation ----------------------------------------------------------- */
static int check_config(const dar_config_t *c, uint16_t *detail)
{
    uint16_t idx = 0xFFFFu;
    if (c->encoder_cpr == 0u) idx = 0;
    else if (c->pwm_freq_hz == 0u) idx = 1;
    else if (c->watchdog_ms == 0u) idx = 2;
    else if (c->state_rate_hz == 0u) idx = 3;
    if (idx == 0xFFFFu) return 0;
    if (detail) *detail = idx;
    return DAR_NACK_BAD_CONFIG;
}

int dar_validate(const dar_msg_t *msg, uint16_t *detail)
{
    int i;
    if (detail) *detail = 0;
    if (!msg) return DAR_NACK_UNKNOWN_TYPE;
    switch (msg->type) {
    case DAR_MSG_HELLO:
        return check_config(&msg->u.hello.config, detail);
    case DAR_MSG_HELLO_ACK:
        return check_config(&msg->u.hello_ack.config, detail);
    case DAR_MSG_COMMAND:
        if (msg->u.command.mode != DAR_MODE_PWM && msg->u.command.mode != DAR_MODE_TORQUE) {
            if (detail) *detail = msg->u.command.mode;
            return DAR_NACK_BAD_MODE;
        }
        if (msg->u.command.flags & (uint8_t)~DAR_CMD_FLAGS_MASK) {
            if (detail) *detail = msg->u.command.flags;
            return DAR_NACK_BAD_FLAGS;
        }
        if (msg->u.command.mode == DAR_MODE_PWM) {
            for (i = 0; i < DAR_N_CHANNELS; ++i) {
                int v = msg->u.command.values[i];
                if (v > DAR_DUTY_FULL_SCALE || v < -DAR_DUTY_FULL_SCALE) {
                    if (detail) *detail = (uint16_t)i;
                    return DAR_NACK_OUT_OF_RANGE;
                }
            }
        }
        return 0;
    case DAR_MSG_STATE:
    case DAR_MSG_HEARTBEAT:
    case DAR_MSG_NACK:
        return 0;
    default:
        return DAR_NACK_UNKNOWN_TYPE;
    }
}

/* ---- encode ------------------------------------------------------------------ */
static void put_config(uint8_t *p, const dar_config_t *c)
{
    put32(p, c->encoder_cpr);
    put32(p + 4, c->pwm_freq_hz);
    put16(p + 8, c->watchdog_ms);
    put16(p + 10, c->state_rate_hz);
}

int dar_encode(const dar_msg_t *msg, uint8_t *out, size_t cap)
{
    int len, i;
    uint8_t *p;
    uint16_t crc;
    if (!msg || !out) return DAR_E_ARG;
    len = dar_payload_size(msg->type);
    if (len < 0) return DAR_E_TYPE;
    if (dar_validate(msg, NULL) != 0) return DAR_E_PAYLOAD;
    if (cap < DAR_OVERHEAD + (size_t)len) return DAR_E_BUFFER;
    out[0] = DAR_SYNC0;
    out[1] = DAR_SYNC1;
    out[2] = (uint8_t)len;
    out[3] = msg->type;
    put16(out + 4, msg->seq);
    p = out + DAR_HEADER_SIZE;
    switch (msg->type) {
    case DAR_MSG_HELLO:
        p[0] = msg->u.hello.version_major;
        p[1] = msg->u.hello.version_minor;
        put_config(p + 2, &msg->u.hello.config);
        break;
    case DAR_MSG_HELLO_ACK:
        p[0] = msg->u.hello_ack.version_major;
        p[1] = msg->u.hello_ack.version_minor;
        p[2] = msg->u.hello_ack.result;
        p[3] = msg->u.hello_ack.capabilities;
        put16(p + 4, msg->u.hello_ack.hello_seq);
        put_config(p + 6, &msg->u.hello_ack.config);
        break;
    case DAR_MSG_COMMAND:
        p[0] = msg->u.command.mode;
        p[1] = msg->u.command.flags;
        for (i = 0; i < DAR_N_CHANNELS; ++i) put16(p + 2 + 2 * i, (uint16_t)msg->u.command.values[i]);
        break;
    case DAR_MSG_STATE:
        put32(p, msg->u.state.t_us);
        for (i = 0; i < DAR_N_CHANNELS; ++i) put32(p + 4 + 4 * i, (uint32_t)msg->u.state.encoders[i]);
        put16(p + 20, msg->u.state.status);
        put16(p + 22, msg->u.state.last_cmd_seq);
        break;
    case DAR_MSG_HEARTBEAT:
        put32(p, msg->u.heartbeat.uptime_ms);
        put32(p + 4, msg->u.heartbeat.rx_frames_ok);
        put16(p + 8, msg->u.heartbeat.rx_crc_errors);
        put16(p + 10, msg->u.heartbeat.rx_resyncs);
        put16(p + 12, msg->u.heartbeat.rx_seq_lost);
        put16(p + 14, msg->u.heartbeat.rx_seq_late);
        break;
    case DAR_MSG_NACK:
        p[0] = msg->u.nack.code;
        p[1] = msg->u.nack.rejected_type;
        put16(p + 2, msg->u.nack.rejected_seq);
        put16(p + 4, msg->u.nack.detail);
        break;
    default:
        return DAR_E_TYPE;
    }
    crc = dar_crc16(out, DAR_HEADER_SIZE + (size_t)len);
    put16(out + DAR_HEADER_SIZE + len, crc);
    return (int)DAR_OVERHEAD + len;
}

/* ---- decode ------------------------------------------------------------------ */
static void get_config(const uint8_t *p, dar_config_t *c)
{
    c->encoder_cpr = get32(p);
    c->pwm_freq_hz = get32(p + 4);
    c->watchdog_ms = get16(p + 8);
    c->state_rate_hz = get16(p + 10);
}

int dar_unpack_payload(uint8_t type, uint16_t seq, const uint8_t *p, size_t len, dar_msg_t *out)
{
    int want = dar_payload_size(type), i;
    if (!out || (!p && len > 0u)) return DAR_E_ARG;
    if (want < 0) return DAR_E_TYPE;
    if (len != (size_t)want) return DAR_E_LENGTH;
    memset(out, 0, sizeof *out);
    out->type = type;
    out->seq = seq;
    switch (type) {
    case DAR_MSG_HELLO:
        out->u.hello.version_major = p[0];
        out->u.hello.version_minor = p[1];
        get_config(p + 2, &out->u.hello.config);
        break;
    case DAR_MSG_HELLO_ACK:
        out->u.hello_ack.version_major = p[0];
        out->u.hello_ack.version_minor = p[1];
        out->u.hello_ack.result = p[2];
        out->u.hello_ack.capabilities = p[3];
        out->u.hello_ack.hello_seq = get16(p + 4);
        get_config(p + 6, &out->u.hello_ack.config);
        break;
    case DAR_MSG_COMMAND:
        out->u.command.mode = p[0];
        out->u.command.flags = p[1];
        for (i = 0; i < DAR_N_CHANNELS; ++i) out->u.command.values[i] = to_i16(get16(p + 2 + 2 * i));
        break;
    case DAR_MSG_STATE:
        out->u.state.t_us = get32(p);
        for (i = 0; i < DAR_N_CHANNELS; ++i) out->u.state.encoders[i] = to_i32(get32(p + 4 + 4 * i));
        out->u.state.status = get16(p + 20);
        out->u.state.last_cmd_seq = get16(p + 22);
        break;
    case DAR_MSG_HEARTBEAT:
        out->u.heartbeat.uptime_ms = get32(p);
        out->u.heartbeat.rx_frames_ok = get32(p + 4);
        out->u.heartbeat.rx_crc_errors = get16(p + 8);
        out->u.heartbeat.rx_resyncs = get16(p + 10);
        out->u.heartbeat.rx_seq_lost = get16(p + 12);
        out->u.heartbeat.rx_seq_late = get16(p + 14);
        break;
    case DAR_MSG_NACK:
        out->u.nack.code = p[0];
        out->u.nack.rejected_type = p[1];
        out->u.nack.rejected_seq = get16(p + 2);
        out->u.nack.detail = get16(p + 4);
        break;
    default:
        return DAR_E_TYPE;
    }
    return DAR_OK;
}

int dar_decode_frame(const uint8_t *f, size_t len, dar_msg_t *out)
{
    size_t plen, end;
    int want, rc;
    if (!out || (!f && len > 0u)) return DAR_E_ARG;
    if (len < DAR_OVERHEAD) return DAR_E_SHORT;
    if (f[0] != DAR_SYNC0 || f[1] != DAR_SYNC1) return DAR_E_SYNC;
    plen = f[2];
    if (plen > DAR_MAX_PAYLOAD || len != DAR_OVERHEAD + plen) return DAR_E_LENGTH;
    want = dar_payload_size(f[3]);
    if (want >= 0 && (size_t)want != plen) return DAR_E_LENGTH;
    end = DAR_HEADER_SIZE + plen;
    if (dar_crc16(f, end) != get16(f + end)) return DAR_E_CRC;
    rc = dar_unpack_payload(f[3], get16(f + 4), f + DAR_HEADER_SIZE, plen, out);
    if (rc != DAR_OK) return rc;
    return dar_validate(out, NULL) == 0 ? DAR_OK : DAR_E_PAYLOAD;
}

/* ---- streaming parser ----------------------------------------------------- */
void dar_parser_init(dar_parser_t *p)
{
    memset(p, 0, sizeof *p);
    p->in_sync = 1;
}

static void discard(dar_parser_t *p, size_t n)
{
    p->stats.bytes_discarded += (uint32_t)n;
    if (p->in_sync) {
        p->stats.resyncs += 1u;
        p->in_sync = 0;
    }
}

/* One pass over p->buf; leaves the undecided tail (< DAR_MAX_FRAME bytes). */
static void process(dar_parser_t *p, dar_frame_cb cb, void *ctx)
{
    const uint8_t *b = p->buf;
    size_t n = p->len, pos = 0;
    while (pos < n) {
        size_t length, end;
        int want;
        if (b[pos] != DAR_SYNC0 || (pos + 1u < n && b[pos + 1u] != DAR_SYNC1)) {
            discard(p, 1u);
            ++pos;
            continue;
        }
        if (n - pos < 4u) break;
        length = b[pos + 2u];
        if (length > DAR_MAX_PAYLOAD) {
            p->stats.oversize += 1u;
            discard(p, 1u);
            ++pos;
            continue;
        }
        want = dar_payload_size(b[pos + 3u]);
        if (want >= 0 && (size_t)want != length) {
            p->stats.bad_length += 1u;
            discard(p, 1u);
            ++pos;
            continue;
        }
        end = pos + DAR_HEADER_SIZE + length;
        if (n < end + DAR_CRC_SIZE) break;
        if (dar_crc16(b + pos, DAR_HEADER_SIZE + length) != get16(b + end)) {
            p->stats.crc_errors += 1u;
            discard(p, 1u);
            ++pos;
            continue;
        }
        {
            dar_raw_frame_t raw;
            dar_msg_t msg;
            int status;
            raw.type = b[pos + 3u];
            raw.seq = get16(b + pos + 4u);
            raw.length = (uint8_t)length;
            raw.payload = b + pos + DAR_HEADER_SIZE;
            p->in_sync = 1;
            if (dar_unpack_payload(raw.type, raw.seq, raw.payload, length, &msg) != DAR_OK) {
                p->stats.unknown_type += 1u; /* lengths of known types were checked above */
                status = DAR_E_TYPE;
            } else if (dar_validate(&msg, NULL) != 0) {
                p->stats.payload_errors += 1u;
                status = DAR_E_PAYLOAD;
            } else {
                p->stats.frames_ok += 1u;
                status = DAR_OK;
            }
            if (cb) cb(ctx, &raw, status == DAR_E_TYPE ? NULL : &msg, status);
        }
        pos = end + DAR_CRC_SIZE;
    }
    if (pos > 0u) {
        memmove(p->buf, p->buf + pos, n - pos);
        p->len = n - pos;
    }
}

void dar_parser_feed(dar_parser_t *p, const uint8_t *data, size_t n, dar_frame_cb cb, void *ctx)
{
    if (!p || (!data && n > 0u)) return;
    while (n > 0u) {
        size_t room = sizeof p->buf - p->len;
        size_t k = n < room ? n : room;
        memcpy(p->buf + p->len, data, k);
        p->len += k;
        data += k;
        n -= k;
        process(p, cb, ctx);
    }
}

void dar_parser_flush(dar_parser_t *p, dar_frame_cb cb, void *ctx)
{
    if (!p) return;
    if (p->len > 0u) p->stats.truncated += 1u;
    while (p->len > 0u) {
        discard(p, 1u);
        memmove(p->buf, p->buf + 1, p->len - 1u);
        p->len -= 1u;
        process(p, cb, ctx);
    }
}

size_t dar_parser_pending(const dar_parser_t *p)
{
    return p ? p->len : 0u;
}

/* ---- sequence numbers ------------------------------------------------------ */
void dar_seq_init(dar_seq_t *t, uint8_t restart_after)
{
    memset(t, 0, sizeof *t);
    t->restart_after = restart_after ? restart_after : 1u;
}

dar_seq_kind_t dar_seq_update(dar_seq_t *t, uint16_t seq, uint16_t *lost)
{
    uint16_t d;
    if (lost) *lost = 0;
    t->received += 1u;
    if (!t->has_last) {
        t->has_last = 1;
        t->last = seq;
        t->late_run = 0;
        return DAR_SEQ_FIRST;
    }
    d = (uint16_t)(seq - t->last);
    if (d == 0u) {
        t->late_run = 0;
        t->duplicates += 1u;
        return DAR_SEQ_DUPLICATE;
    }
    if (d < 0x8000u) {
        t->last = seq;
        t->late_run = 0;
        t->lost += (uint32_t)(d - 1u);
        if (lost) *lost = (uint16_t)(d - 1u);
        return d == 1u ? DAR_SEQ_IN_ORDER : DAR_SEQ_GAP;
    }
    t->late_run += 1u;
    if (t->late_run >= t->restart_after) {
        t->last = seq;
        t->late_run = 0;
        t->restarts += 1u;
        return DAR_SEQ_RESTART;
    }
    t->late += 1u;
    return DAR_SEQ_LATE;
}

int dar_seq_is_fresh(dar_seq_kind_t kind)
{
    return kind == DAR_SEQ_FIRST || kind == DAR_SEQ_IN_ORDER || kind == DAR_SEQ_GAP || kind == DAR_SEQ_RESTART;
}
