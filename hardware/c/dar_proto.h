/*
 * dar_proto.h - host <-> myRIO-1900 serial protocol, version 1.0.
 *
 * C99, no dynamic memory, no dependencies beyond <stdint.h>/<stddef.h>.
 * The wire format is specified in docs/myrio_protocol.md; this file and
 * dar_control/hardware/protocol/ implement the same document and are
 * checked against its test vectors.
 *
 * Frame (multi-byte fields little-endian):
 *   A5 5A | LEN u8 | TYPE u8 | SEQ u16 | PAYLOAD[LEN] | CRC u16
 *   CRC-16/CCITT-FALSE over every byte before the CRC (sync included).
 *
 * Not thread-safe per object; one parser per receiving port.
 */
#ifndef DAR_PROTO_H
#define DAR_PROTO_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define DAR_PROTO_VERSION_MAJOR 1u
#define DAR_PROTO_VERSION_MINOR 0u

#define DAR_SYNC0 0xA5u
#define DAR_SYNC1 0x5Au
#define DAR_HEADER_SIZE 6u
#define DAR_CRC_SIZE 2u
#define DAR_OVERHEAD (DAR_HEADER_SIZE + DAR_CRC_SIZE)
#define DAR_MAX_PAYLOAD 64u
#define DAR_MAX_FRAME (DAR_OVERHEAD + DAR_MAX_PAYLOAD)
#define DAR_N_CHANNELS 4
#define DAR_DUTY_FULL_SCALE 10000

#define DAR_DEFAULT_ENCODER_CPR 4096u
#define DAR_DEFAULT_PWM_FREQ_HZ 20000u
#define DAR_DEFAULT_WATCHDOG_MS 50u
#define DAR_DEFAULT_STATE_RATE_HZ 1000u
#define DAR_HEARTBEAT_PERIOD_MS 100u

/* TYPE byte */
enum {
    DAR_MSG_HELLO = 0x01,
    DAR_MSG_HELLO_ACK = 0x02,
    DAR_MSG_COMMAND = 0x10,
    DAR_MSG_STATE = 0x20,
    DAR_MSG_HEARTBEAT = 0x30,
    DAR_MSG_NACK = 0x7F
};

/* Payload sizes (LEN) */
#define DAR_LEN_HELLO 14u
#define DAR_LEN_HELLO_ACK 18u
#define DAR_LEN_COMMAND 10u
#define DAR_LEN_STATE 24u
#define DAR_LEN_HEARTBEAT 16u
#define DAR_LEN_NACK 6u

/* COMMAND.mode */
enum { DAR_MODE_PWM = 0, DAR_MODE_TORQUE = 1 };

/* COMMAND.flags */
enum {
    DAR_CMD_ENABLE = 0x01,
    DAR_CMD_ESTOP = 0x02,
    DAR_CMD_CLEAR_FAULTS = 0x04,
    DAR_CMD_FLAGS_MASK = 0x07
};

/* STATE.status */
enum {
    DAR_ST_ENABLED = 1u << 0,
    DAR_ST_WATCHDOG = 1u << 1,
    DAR_ST_ESTOP = 1u << 2,
    DAR_ST_CONFIGURED = 1u << 3,
    DAR_ST_LOOP_OVERRUN = 1u << 4,
    DAR_ST_ENCODER_FAULT = 1u << 5,
    DAR_ST_DRIVER_FAULT = 1u << 6,
    DAR_ST_RX_ERROR = 1u << 7,
    DAR_ST_SATURATED = 1u << 8,
    DAR_ST_TORQUE_MODE = 1u << 9
};

/* HELLO_ACK.capabilities */
enum { DAR_CAP_TORQUE_MODE = 0x01 };

/* HELLO_ACK.result */
enum { DAR_HELLO_OK = 0, DAR_HELLO_ADJUSTED = 1, DAR_HELLO_VERSION_MISMATCH = 2, DAR_HELLO_REJECTED = 3 };

/* NACK.code */
enum {
    DAR_NACK_VERSION = 1,
    DAR_NACK_NOT_CONFIGURED = 2,
    DAR_NACK_BAD_MODE = 3,
    DAR_NACK_OUT_OF_RANGE = 4,
    DAR_NACK_BAD_CONFIG = 5,
    DAR_NACK_UNKNOWN_TYPE = 6,
    DAR_NACK_LATCHED = 7,
    DAR_NACK_BAD_FLAGS = 8
};

/* Return codes (negative = error). dar_err_name() gives the short names
 * used by the protocol document: short, sync, length, crc, type, payload. */
enum {
    DAR_OK = 0,
    DAR_E_SHORT = -1,
    DAR_E_SYNC = -2,
    DAR_E_LENGTH = -3,
    DAR_E_CRC = -4,
    DAR_E_TYPE = -5,
    DAR_E_PAYLOAD = -6,
    DAR_E_BUFFER = -7,
    DAR_E_ARG = -8
};

typedef struct {
    uint32_t encoder_cpr;  /* >= 1, counts/rev as reported */
    uint32_t pwm_freq_hz;  /* >= 1 */
    uint16_t watchdog_ms;  /* >= 1 (cannot be disabled) */
    uint16_t state_rate_hz; /* >= 1 */
} dar_config_t;

typedef struct {
    uint8_t version_major;
    uint8_t version_minor;
    dar_config_t config;
} dar_hello_t;

typedef struct {
    uint8_t version_major;
    uint8_t version_minor;
    uint8_t result;
    uint8_t capabilities;
    uint16_t hello_seq;
    dar_config_t config;
} dar_hello_ack_t;

typedef struct {
    uint8_t mode;
    uint8_t flags;
    int16_t values[DAR_N_CHANNELS]; /* PWM: 1/100 %, |v| <= 10000; TORQUE: mN*m */
} dar_command_t;

typedef struct {
    uint32_t t_us;                    /* myRIO clock, wraps at 2^32 */
    int32_t encoders[DAR_N_CHANNELS];
    uint16_t status;
    uint16_t last_cmd_seq;
} dar_state_t;

typedef struct {
    uint32_t uptime_ms;
    uint32_t rx_frames_ok;
    uint16_t rx_crc_errors;
    uint16_t rx_resyncs;
    uint16_t rx_seq_lost;
    uint16_t rx_seq_late;
} dar_heartbeat_t;

typedef struct {
    uint8_t code;
    uint8_t rejected_type;
    uint16_t rejected_seq;
    uint16_t detail;
} dar_nack_t;

typedef struct {
    uint8_t type; /* DAR_MSG_* selects the union member */
    uint16_t seq;
    union {
        dar_hello_t hello;
        dar_hello_ack_t hello_ack;
        dar_command_t command;
        dar_state_t state;
        dar_heartbeat_t heartbeat;
        dar_nack_t nack;
    } u;
} dar_msg_t;

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0).
 * dar_crc16("123456789", 9) == 0x29B1. */
uint16_t dar_crc16(const uint8_t *data, size_t len);
uint16_t dar_crc16_update(uint16_t crc, const uint8_t *data, size_t len);

const char *dar_err_name(int err);
const char *dar_type_name(uint8_t type); /* NULL if unknown */
int dar_payload_size(uint8_t type);       /* LEN of a known TYPE, else -1 */

/* Semantic checks of a message (ranges, modes, flags). Returns 0 when valid,
 * else the DAR_NACK_* code to answer with; *detail (may be NULL) receives
 * the first zero config field index (BAD_CONFIG), the mode (BAD_MODE), the
 * flags (BAD_FLAGS) or the lowest channel out of range (OUT_OF_RANGE),
 * checked in that order (docs/myrio_protocol.md §4.7). */
int dar_validate(const dar_msg_t *msg, uint16_t *detail);

/* Encode msg into out[cap]. Returns the frame size (8 + LEN) or
 * DAR_E_TYPE, DAR_E_PAYLOAD (dar_validate failed), DAR_E_BUFFER, DAR_E_ARG. */
int dar_encode(const dar_msg_t *msg, uint8_t *out, size_t cap);

/* Unpack a payload without semantic checks (type, seq copied into out).
 * Returns DAR_OK, DAR_E_TYPE or DAR_E_LENGTH. */
int dar_unpack_payload(uint8_t type, uint16_t seq, const uint8_t *payload, size_t len, dar_msg_t *out);

/* Decode exactly one complete frame: DAR_OK or DAR_E_SHORT, DAR_E_SYNC,
 * DAR_E_LENGTH, DAR_E_CRC, DAR_E_TYPE, DAR_E_PAYLOAD (checked in that order). */
int dar_decode_frame(const uint8_t *frame, size_t len, dar_msg_t *out);

/* ---- streaming parser ---------------------------------------------------- */
typedef struct {
    uint32_t frames_ok;
    uint32_t crc_errors;
    uint32_t oversize;
    uint32_t bad_length;
    uint32_t unknown_type;
    uint32_t payload_errors;
    uint32_t truncated;
    uint32_t resyncs;
    uint32_t bytes_discarded;
} dar_parser_stats_t;

typedef struct {
    uint8_t type;
    uint16_t seq;
    uint8_t length;
    const uint8_t *payload; /* valid only during the callback */
} dar_raw_frame_t;

/* Called for every CRC-valid frame. status: DAR_OK (msg decoded and valid),
 * DAR_E_TYPE (unknown TYPE, msg is NULL), DAR_E_PAYLOAD (msg holds the
 * unpacked fields that failed dar_validate; answer with a NACK). */
typedef void (*dar_frame_cb)(void *ctx, const dar_raw_frame_t *raw, const dar_msg_t *msg, int status);

typedef struct {
    uint8_t buf[DAR_MAX_FRAME];
    size_t len;
    int in_sync;
    dar_parser_stats_t stats;
} dar_parser_t;

void dar_parser_init(dar_parser_t *p);
/* Feed any bytes (any chunking gives the same frames and counters). cb may be NULL. */
void dar_parser_feed(dar_parser_t *p, const uint8_t *data, size_t n, dar_frame_cb cb, void *ctx);
/* The line has been idle (e.g. 2 ms without a byte): treat the pending
 * candidate as truncated, drop its first byte and rescan until nothing is
 * pending. Without this, a false header followed by silence holds back the
 * frames behind it until more bytes arrive. */
void dar_parser_flush(dar_parser_t *p, dar_frame_cb cb, void *ctx);
size_t dar_parser_pending(const dar_parser_t *p);

/* ---- sequence numbers ---------------------------------------------------- */
typedef enum {
    DAR_SEQ_FIRST = 0,
    DAR_SEQ_IN_ORDER = 1,
    DAR_SEQ_GAP = 2,
    DAR_SEQ_DUPLICATE = 3,
    DAR_SEQ_LATE = 4,
    DAR_SEQ_RESTART = 5
} dar_seq_kind_t;

typedef struct {
    uint16_t last;
    uint8_t has_last;
    uint8_t restart_after;
    uint8_t late_run;
    uint32_t received, lost, duplicates, late, restarts;
} dar_seq_t;

void dar_seq_init(dar_seq_t *t, uint8_t restart_after); /* 0 is taken as 1 */
dar_seq_kind_t dar_seq_update(dar_seq_t *t, uint16_t seq, uint16_t *lost);
int dar_seq_is_fresh(dar_seq_kind_t kind); /* 1: newer than all seen, may be applied */

#ifdef __cplusplus
}
#endif

#endif /* DAR_PROTO_H */
