/*
 * dar_proto_cli.c - tiny test driver for dar_proto.c (used by test/test_protocol_c.py).
 *
 *   dar_proto_cli decode        stdin: one hex frame per line -> one JSON line each
 *                               ({"type": ..., "seq": ..., fields} or {"error": "<kind>"})
 *   dar_proto_cli encode        stdin: "TYPE SEQ v1 v2 ..." (payload fields in wire order)
 *                               -> hex frame, or "error <kind>"
 *   dar_proto_cli stream [K]    stdin: hex text of a byte stream (whitespace ignored,
 *                               '/' = idle line -> dar_parser_flush), fed to the
 *                               parser K bytes at a time (default 1);
 *                               -> one JSON line per accepted frame, then {"stats": {...}}
 *   dar_proto_cli rejects [K]   as stream, and each CRC-valid refused frame as
 *                               {"rejected": TYPE, "seq": ..., "code": NACK code, "detail": ...}
 *   dar_proto_cli seq [R]       stdin: one SEQ per line -> "kind lost" lines, then counters
 *   dar_proto_cli crc           stdin: one hex string per line -> CRC as 4 hex digits
 */
#include "dar_proto.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define LINE_MAX_CHARS 8192
#define STREAM_MAX (1u << 20)

static char line[LINE_MAX_CHARS];
static uint8_t bytes[STREAM_MAX];

static int hexval(int c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* Parse hex digits from s (whitespace ignored) into out; returns count or -1. */
static long parse_hex(const char *s, uint8_t *out, size_t cap)
{
    size_t n = 0;
    int hi = -1;
    for (; *s; ++s) {
        int v;
        if (*s == ' ' || *s == '\t' || *s == '\n' || *s == '\r') continue;
        v = hexval((unsigned char)*s);
        if (v < 0) return -1;
        if (hi < 0) {
            hi = v;
        } else {
            if (n >= cap) return -1;
            out[n++] = (uint8_t)((hi << 4) | v);
            hi = -1;
        }
    }
    return hi < 0 ? (long)n : -1;
}

static void print_config(const dar_config_t *c)
{
    printf("\"config\": {\"encoder_cpr\": %lu, \"pwm_freq_hz\": %lu, \"watchdog_ms\": %u, \"state_rate_hz\": %u}",
           (unsigned long)c->encoder_cpr, (unsigned long)c->pwm_freq_hz, (unsigned)c->watchdog_ms,
           (unsigned)c->state_rate_hz);
}

static void print_msg(const dar_msg_t *m)
{
    printf("{\"type\": \"%s\", \"seq\": %u, ", dar_type_name(m->type), (unsigned)m->seq);
    switch (m->type) {
    case DAR_MSG_HELLO:
        printf("\"version_major\": %u, \"version_minor\": %u, ", (unsigned)m->u.hello.version_major,
               (unsigned)m->u.hello.version_minor);
        print_config(&m->u.hello.config);
        break;
    case DAR_MSG_HELLO_ACK:
        printf("\"version_major\": %u, \"version_minor\": %u, \"result\": %u, \"capabilities\": %u, "
               "\"hello_seq\": %u, ",
               (unsigned)m->u.hello_ack.version_major, (unsigned)m->u.hello_ack.version_minor,
               (unsigned)m->u.hello_ack.result, (unsigned)m->u.hello_ack.capabilities,
               (unsigned)m->u.hello_ack.hello_seq);
        print_config(&m->u.hello_ack.config);
        break;
    case DAR_MSG_COMMAND:
        printf("\"mode\": %u, \"flags\": %u, \"values\": [%d, %d, %d, %d]", (unsigned)m->u.command.mode,
               (unsigned)m->u.command.flags, m->u.command.values[0], m->u.command.values[1],
               m->u.command.values[2], m->u.command.values[3]);
        break;
    case DAR_MSG_STATE:
        printf("\"t_us\": %lu, \"encoders\": [%ld, %ld, %ld, %ld], \"status\": %u, \"last_cmd_seq\": %u",
               (unsigned long)m->u.state.t_us, (long)m->u.state.encoders[0], (long)m->u.state.encoders[1],
               (long)m->u.state.encoders[2], (long)m->u.state.encoders[3], (unsigned)m->u.state.status,
               (unsigned)m->u.state.last_cmd_seq);
        break;
    case DAR_MSG_HEARTBEAT:
        printf("\"uptime_ms\": %lu, \"rx_frames_ok\": %lu, \"rx_crc_errors\": %u, \"rx_resyncs\": %u, "
               "\"rx_seq_lost\": %u, \"rx_seq_late\": %u",
               (unsigned long)m->u.heartbeat.uptime_ms, (unsigned long)m->u.heartbeat.rx_frames_ok,
               (unsigned)m->u.heartbeat.rx_crc_errors, (unsigned)m->u.heartbeat.rx_resyncs,
               (unsigned)m->u.heartbeat.rx_seq_lost, (unsigned)m->u.heartbeat.rx_seq_late);
        break;
    case DAR_MSG_NACK:
        printf("\"code\": %u, \"rejected_type\": %u, \"rejected_seq\": %u, \"detail\": %u",
               (unsigned)m->u.nack.code, (unsigned)m->u.nack.rejected_type, (unsigned)m->u.nack.rejected_seq,
               (unsigned)m->u.nack.detail);
        break;
    default:
        break;
    }
    printf("}\n");
}

static int cmd_decode(void)
{
    while (fgets(line, sizeof line, stdin)) {
        dar_msg_t m;
        long n = parse_hex(line, bytes, STREAM_MAX);
        int rc;
        if (n < 0) {
            printf("{\"error\": \"hex\"}\n");
            continue;
        }
        rc = dar_decode_frame(bytes, (size_t)n, &m);
        if (rc == DAR_OK) print_msg(&m);
        else printf("{\"error\": \"%s\"}\n", dar_err_name(rc));
    }
    return 0;
}

static int name_to_type(const char *s)
{
    int t;
    for (t = 0; t < 256; ++t) {
        const char *nm = dar_type_name((uint8_t)t);
        if (nm && strcmp(nm, s) == 0) return t;
    }
    return -1;
}

static int cmd_encode(void)
{
    while (fgets(line, sizeof line, stdin)) {
        char name[32];
        long v[16];
        int nv = 0, off = 0, used = 0, type, rc, i;
        unsigned long seq;
        dar_msg_t m;
        uint8_t out[DAR_MAX_FRAME];
        if (sscanf(line, "%31s %lu%n", name, &seq, &off) != 2) {
            printf("error arg\n");
            continue;
        }
        while (nv < 16 && sscanf(line + off, "%ld%n", &v[nv], &used) == 1) {
            off += used;
            ++nv;
        }
        type = name_to_type(name);
        if (type < 0) {
            printf("error type\n");
            continue;
        }
        memset(&m, 0, sizeof m);
        m.type = (uint8_t)type;
        m.seq = (uint16_t)seq;
        switch (type) {
        case DAR_MSG_HELLO:
            if (nv != 6) goto bad;
            m.u.hello.version_major = (uint8_t)v[0];
            m.u.hello.version_minor = (uint8_t)v[1];
            m.u.hello.config.encoder_cpr = (uint32_t)v[2];
            m.u.hello.config.pwm_freq_hz = (uint32_t)v[3];
            m.u.hello.config.watchdog_ms = (uint16_t)v[4];
            m.u.hello.config.state_rate_hz = (uint16_t)v[5];
            break;
        case DAR_MSG_HELLO_ACK:
            if (nv != 9) goto bad;
            m.u.hello_ack.version_major = (uint8_t)v[0];
            m.u.hello_ack.version_minor = (uint8_t)v[1];
            m.u.hello_ack.result = (uint8_t)v[2];
            m.u.hello_ack.capabilities = (uint8_t)v[3];
            m.u.hello_ack.hello_seq = (uint16_t)v[4];
            m.u.hello_ack.config.encoder_cpr = (uint32_t)v[5];
            m.u.hello_ack.config.pwm_freq_hz = (uint32_t)v[6];
            m.u.hello_ack.config.watchdog_ms = (uint16_t)v[7];
            m.u.hello_ack.config.state_rate_hz = (uint16_t)v[8];
            break;
        case DAR_MSG_COMMAND:
            if (nv != 6) goto bad;
            m.u.command.mode = (uint8_t)v[0];
            m.u.command.flags = (uint8_t)v[1];
            for (i = 0; i < 4; ++i) m.u.command.values[i] = (int16_t)v[2 + i];
            break;
        case DAR_MSG_STATE:
            if (nv != 7) goto bad;
            m.u.state.t_us = (uint32_t)v[0];
            for (i = 0; i < 4; ++i) m.u.state.encoders[i] = (int32_t)v[1 + i];
            m.u.state.status = (uint16_t)v[5];
            m.u.state.last_cmd_seq = (uint16_t)v[6];
            break;
        case DAR_MSG_HEARTBEAT:
            if (nv != 6) goto bad;
            m.u.heartbeat.uptime_ms = (uint32_t)v[0];
            m.u.heartbeat.rx_frames_ok = (uint32_t)v[1];
            m.u.heartbeat.rx_crc_errors = (uint16_t)v[2];
            m.u.heartbeat.rx_resyncs = (uint16_t)v[3];
            m.u.heartbeat.rx_seq_lost = (uint16_t)v[4];
            m.u.heartbeat.rx_seq_late = (uint16_t)v[5];
            break;
        case DAR_MSG_NACK:
            if (nv != 4) goto bad;
            m.u.nack.code = (uint8_t)v[0];
            m.u.nack.rejected_type = (uint8_t)v[1];
            m.u.nack.rejected_seq = (uint16_t)v[2];
            m.u.nack.detail = (uint16_t)v[3];
            break;
        default:
            goto bad;
        }
        rc = dar_encode(&m, out, sizeof out);
        if (rc < 0) {
            printf("error %s\n", dar_err_name(rc));
            continue;
        }
        for (i = 0; i < rc; ++i) printf("%02x", out[i]);
        printf("\n");
        continue;
    bad:
        printf("error arg\n");
    }
    return 0;
}

static int show_rejected = 0;

static void on_frame(void *ctx, const dar_raw_frame_t *raw, const dar_msg_t *msg, int status)
{
    uint16_t detail = 0;
    int code;
    (void)ctx;
    if (status == DAR_OK && msg) {
        print_msg(msg);
    } else if (show_rejected) {
        code = status == DAR_E_TYPE ? DAR_NACK_UNKNOWN_TYPE : dar_validate(msg, &detail);
        printf("{\"rejected\": %u, \"seq\": %u, \"code\": %d, \"detail\": %u}\n", (unsigned)raw->type,
               (unsigned)raw->seq, code, (unsigned)detail);
    }
}

static void feed_chunked(dar_parser_t *p, const uint8_t *data, size_t n, size_t chunk)
{
    size_t off;
    for (off = 0; off < n; off += chunk) {
        size_t k = n - off < chunk ? n - off : chunk;
        dar_parser_feed(p, data + off, k, on_frame, NULL);
    }
}

/* Hex text; a '/' marks an idle line (dar_parser_flush). */
static int cmd_stream(size_t chunk)
{
    static char text[2u * STREAM_MAX + 1024u];
    size_t got = fread(text, 1, sizeof text - 1u, stdin), n = 0, i;
    int hi = -1;
    dar_parser_t p;
    const dar_parser_stats_t *s = &p.stats;
    dar_parser_init(&p);
    for (i = 0; i <= got; ++i) {
        int c = i < got ? (unsigned char)text[i] : '/';
        int v;
        if (c == ' ' || c == '\t' || c == '\n' || c == '\r') continue;
        if (c == '/') {
            if (hi >= 0) {
                printf("{\"error\": \"hex\"}\n");
                return 1;
            }
            feed_chunked(&p, bytes, n, chunk);
            n = 0;
            if (i < got) dar_parser_flush(&p, on_frame, NULL);
            continue;
        }
        v = hexval(c);
        if (v < 0 || n >= STREAM_MAX) {
            printf("{\"error\": \"hex\"}\n");
            return 1;
        }
        if (hi < 0) {
            hi = v;
        } else {
            bytes[n++] = (uint8_t)((hi << 4) | v);
            hi = -1;
        }
    }
    printf("{\"stats\": {\"frames_ok\": %lu, \"crc_errors\": %lu, \"oversize\": %lu, \"bad_length\": %lu, "
           "\"unknown_type\": %lu, \"payload_errors\": %lu, \"truncated\": %lu, \"resyncs\": %lu, "
           "\"bytes_discarded\": %lu}, \"pending\": %lu}\n",
           (unsigned long)s->frames_ok, (unsigned long)s->crc_errors, (unsigned long)s->oversize,
           (unsigned long)s->bad_length, (unsigned long)s->unknown_type, (unsigned long)s->payload_errors,
           (unsigned long)s->truncated, (unsigned long)s->resyncs, (unsigned long)s->bytes_discarded,
           (unsigned long)dar_parser_pending(&p));
    return 0;
}

static int cmd_seq(unsigned restart_after)
{
    dar_seq_t t;
    dar_seq_init(&t, (uint8_t)restart_after);
    while (fgets(line, sizeof line, stdin)) {
        unsigned long s;
        uint16_t lost;
        dar_seq_kind_t k;
        if (sscanf(line, "%lu", &s) != 1) continue;
        k = dar_seq_update(&t, (uint16_t)s, &lost);
        printf("%d %u\n", (int)k, (unsigned)lost);
    }
    printf("counters %lu %lu %lu %lu %lu\n", (unsigned long)t.received, (unsigned long)t.lost,
           (unsigned long)t.duplicates, (unsigned long)t.late, (unsigned long)t.restarts);
    return 0;
}

static int cmd_crc(void)
{
    while (fgets(line, sizeof line, stdin)) {
        long n = parse_hex(line, bytes, STREAM_MAX);
        if (n < 0) printf("error hex\n");
        else printf("%04x\n", (unsigned)dar_crc16(bytes, (size_t)n));
    }
    return 0;
}

int main(int argc, char **argv)
{
    if (argc >= 2 && strcmp(argv[1], "decode") == 0) return cmd_decode();
    if (argc >= 2 && strcmp(argv[1], "encode") == 0) return cmd_encode();
    if (argc >= 2 && strcmp(argv[1], "stream") == 0) {
        long k = argc >= 3 ? strtol(argv[2], NULL, 10) : 1;
        return cmd_stream(k > 0 ? (size_t)k : 1u);
    }
    if (argc >= 2 && strcmp(argv[1], "rejects") == 0) {
        long k = argc >= 3 ? strtol(argv[2], NULL, 10) : 1;
        show_rejected = 1;
        return cmd_stream(k > 0 ? (size_t)k : 1u);
    }
    if (argc >= 2 && strcmp(argv[1], "seq") == 0) {
        long r = argc >= 3 ? strtol(argv[2], NULL, 10) : 3;
        return cmd_seq(r > 0 && r < 256 ? (unsigned)r : 3u);
    }
    if (argc >= 2 && strcmp(argv[1], "crc") == 0) return cmd_crc();
    fprintf(stderr, "usage: %s decode|encode|stream [chunk]|rejects [chunk]|seq [restart_after]|crc\n", argv[0]);
    return 2;
}
