/*
 * dxl: the joints' last hop, Dynamixel Protocol 2.0 instruction and status packets (C99, no
 * allocation, no I/O: the port writes the bytes to its half-duplex UART).
 *
 * Packet: FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS | CRC_L CRC_H, LEN = bytes after LEN
 * (instruction, parameters, CRC), CRC-16 (polynomial 0x8005, initial 0, not reflected) over
 * everything before it, byte stuffing (FD inserted after every FF FF FD from the instruction
 * on). SYNC_WRITE (0x83) / SYNC_READ (0x82) go to the broadcast id 0xFE; every servo answers a
 * SYNC_READ with one status packet (0x55). X-series registers: Goal Position 116 and Present
 * Position 132, 4 bytes each (signed, 4096 ticks per revolution).
 */
#ifndef DXL_H
#define DXL_H

#include <stddef.h>
#include <stdint.h>

#define DXL_BROADCAST_ID 0xFEu
#define DXL_INST_SYNC_READ 0x82u
#define DXL_INST_SYNC_WRITE 0x83u
#define DXL_INST_STATUS 0x55u
#define DXL_ADDR_GOAL_POSITION 116u
#define DXL_ADDR_PRESENT_POSITION 132u
#define DXL_LEN_POSITION 4u
#define DXL_MAX_PACKET 256u

uint16_t dxl_crc16(uint16_t crc, const uint8_t *data, size_t len);

/* A full packet (header, stuffing, CRC) of ``inst`` with ``params`` for ``id`` into out;
 * returns its length, 0 if it does not fit in cap. */
size_t dxl_packet(uint8_t *out, size_t cap, uint8_t id, uint8_t inst, const uint8_t *params, size_t nparams);

/* SYNC_WRITE of ``len`` bytes at ``addr`` to n servos; data holds n x len bytes (ids' order). */
size_t dxl_sync_write(uint8_t *out, size_t cap, uint16_t addr, uint16_t len, const uint8_t *ids,
                      const uint8_t *data, size_t n);
/* SYNC_READ of ``len`` bytes at ``addr`` from n servos. */
size_t dxl_sync_read(uint8_t *out, size_t cap, uint16_t addr, uint16_t len, const uint8_t *ids, size_t n);
/* A status packet (what a servo sends): error byte then params. */
size_t dxl_status(uint8_t *out, size_t cap, uint8_t id, uint8_t error, const uint8_t *params, size_t nparams);

/* Parse one status packet at the start of buf (stuffing removed, CRC checked). Returns the
 * bytes consumed (> 0) with id, error and the params (up to cap), 0 if incomplete, -1 if not a
 * valid status packet. */
int dxl_parse_status(const uint8_t *buf, size_t len, uint8_t *id, uint8_t *error, uint8_t *params,
                     size_t params_cap, size_t *nparams);

/* The two joints: goal positions in rad -> SYNC_WRITE of Goal Position; present positions ->
 * SYNC_READ. ticks = zero_tick + round(rad * ticks_per_rev / 2 pi). */
typedef struct {
    uint8_t ids[2];
    int32_t zero_tick[2];
    int32_t ticks_per_rev;
    int32_t sign[2]; /* +1 or -1: the servo's direction against the joint's */
} dxl_joints_t;

void dxl_joints_default(dxl_joints_t *j);
int32_t dxl_rad_to_ticks(const dxl_joints_t *j, int k, float rad);
float dxl_ticks_to_rad(const dxl_joints_t *j, int k, int32_t ticks);
size_t dxl_write_goal_positions(uint8_t *out, size_t cap, const dxl_joints_t *j, const float rad[2]);
size_t dxl_read_present_positions(uint8_t *out, size_t cap, const dxl_joints_t *j);
/* One servo's answer to dxl_read_present_positions: which joint (0/1, -1 unknown id), angle. */
int dxl_present_position_from_status(const dxl_joints_t *j, const uint8_t *buf, size_t len, int *joint,
                                     float *rad, uint8_t *error);

#endif
