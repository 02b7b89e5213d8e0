/* dxl: Dynamixel Protocol 2.0 packets, see dxl.h. */
#include "dxl.h"

#include <math.h>
#include <string.h>

uint16_t dxl_crc16(uint16_t crc, const uint8_t *data, size_t len)
{
    for (size_t i = 0; i < len; i++) {
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (int b = 0; b < 8; b++) crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x8005u) : (uint16_t)(crc << 1);
    }
    return crc;
}

size_t dxl_packet(uint8_t *out, size_t cap, uint8_t id, uint8_t inst, const uint8_t *params, size_t nparams)
{
    /* the unstuffed body: LEN_L LEN_H INST PARAMS (the look-back of the stuffing rule may reach
     * into the length bytes, as in the reference SDK) */
    uint8_t raw[DXL_MAX_PACKET];
    size_t len_in = nparams + 3u;
    if (nparams + 3u > sizeof(raw) || len_in > 0xFFFFu) return 0;
    raw[0] = (uint8_t)(len_in & 0xFFu);
    raw[1] = (uint8_t)(len_in >> 8);
    raw[2] = inst;
    if (nparams) memcpy(raw + 3, params, nparams);
    size_t o = 7; /* FF FF FD 00 ID LEN_L LEN_H */
    if (cap < o) return 0;
    for (size_t i = 2; i < nparams + 3u; i++) {
        if (o + 1 > cap) return 0;
        out[o++] = raw[i];
        if (raw[i] == 0xFDu && raw[i - 1] == 0xFFu && raw[i - 2] == 0xFFu) {
            if (o + 1 > cap) return 0;
            out[o++] = 0xFDu;
        }
    }
    size_t len_out = o - 7 + 2;
    if (o + 2 > cap) return 0;
    out[0] = 0xFFu;
    out[1] = 0xFFu;
    out[2] = 0xFDu;
    out[3] = 0x00u;
    out[4] = id;
    out[5] = (uint8_t)(len_out & 0xFFu);
    out[6] = (uint8_t)(len_out >> 8);
    uint16_t crc = dxl_crc16(0, out, o);
    out[o++] = (uint8_t)(crc & 0xFFu);
    out[o++] = (uint8_t)(crc >> 8);
    return o;
}

size_t dxl_sync_write(uint8_t *out, size_t cap, uint16_t addr, uint16_t len, const uint8_t *ids,
                      const uint8_t *data, size_t n)
{
    uint8_t p[DXL_MAX_PACKET];
    size_t k = 0;
    if (4u + n * (1u + len) > sizeof(p)) return 0;
    p[k++] = (uint8_t)(addr & 0xFFu);
    p[k++] = (uint8_t)(addr >> 8);
    p[k++] = (uint8_t)(len & 0xFFu);
    p[k++] = (uint8_t)(len >> 8);
    for (size_t i = 0; i < n; i++) {
        p[k++] = ids[i];
        memcpy(p + k, data + i * len, len);
        k += len;
    }
    return dxl_packet(out, cap, DXL_BROADCAST_ID, DXL_INST_SYNC_WRITE, p, k);
}

size_t dxl_sync_read(uint8_t *out, size_t cap, uint16_t addr, uint16_t len, const uint8_t *ids, size_t n)
{
    uint8_t p[DXL_MAX_PACKET];
    size_t k = 0;
    if (4u + n > sizeof(p)) return 0;
    p[k++] = (uint8_t)(addr & 0xFFu);
    p[k++] = (uint8_t)(addr >> 8);
    p[k++] = (uint8_t)(len & 0xFFu);
    p[k++] = (uint8_t)(len >> 8);
    memcpy(p + k, ids, n);
    k += n;
    return dxl_packet(out, cap, DXL_BROADCAST_ID, DXL_INST_SYNC_READ, p, k);
}

size_t dxl_status(uint8_t *out, size_t cap, uint8_t id, uint8_t error, const uint8_t *params, size_t nparams)
{
    uint8_t p[DXL_MAX_PACKET];
    if (nparams + 1u > sizeof(p)) return 0;
    p[0] = error;
    if (nparams) memcpy(p + 1, params, nparams);
    return dxl_packet(out, cap, id, DXL_INST_STATUS, p, nparams + 1u);
}

int dxl_parse_status(const uint8_t *buf, size_t len, uint8_t *id, uint8_t *error, uint8_t *params,
                     size_t params_cap, size_t *nparams)
{
    if (len < 7) return 0;
    if (buf[0] != 0xFFu || buf[1] != 0xFFu || buf[2] != 0xFDu || buf[3] != 0x00u) return -1;
    size_t plen = (size_t)buf[5] | ((size_t)buf[6] << 8);
    if (plen < 4) return -1; /* INST ERR CRC CRC */
    size_t total = 7 + plen;
    if (len < total) return 0;
    uint16_t crc = dxl_crc16(0, buf, total - 2);
    if ((uint8_t)(crc & 0xFFu) != buf[total - 2] || (uint8_t)(crc >> 8) != buf[total - 1]) return -1;
    if (buf[7] != DXL_INST_STATUS) return -1;
    /* remove stuffing: drop the FD that follows FF FF FD in the stuffed stream */
    size_t n = 0;
    for (size_t i = 8; i < total - 2; i++) {
        if (buf[i] == 0xFDu && i >= 10 && buf[i - 1] == 0xFDu && buf[i - 2] == 0xFFu && buf[i - 3] == 0xFFu)
            continue;
        if (i == 8) {
            *error = buf[i];
            continue;
        }
        if (n < params_cap) params[n] = buf[i];
        n++;
    }
    *id = buf[4];
    *nparams = n;
    return (int)total;
}

void dxl_joints_default(dxl_joints_t *j)
{
    j->ids[0] = 1;
    j->ids[1] = 2;
    j->zero_tick[0] = 2048;
    j->zero_tick[1] = 2048;
    j->ticks_per_rev = 4096;
    j->sign[0] = 1;
    j->sign[1] = 1;
}

int32_t dxl_rad_to_ticks(const dxl_joints_t *j, int k, float rad)
{
    double t = (double)rad * (double)j->ticks_per_rev / 6.283185307179586;
    return j->zero_tick[k] + j->sign[k] * (int32_t)lround(t);
}

float dxl_ticks_to_rad(const dxl_joints_t *j, int k, int32_t ticks)
{
    return (float)((double)(j->sign[k] * (ticks - j->zero_tick[k])) * 6.283185307179586 / (double)j->ticks_per_rev);
}

size_t dxl_write_goal_positions(uint8_t *out, size_t cap, const dxl_joints_t *j, const float rad[2])
{
    uint8_t data[8];
    for (int k = 0; k < 2; k++) {
        uint32_t t = (uint32_t)dxl_rad_to_ticks(j, k, rad[k]);
        for (int b = 0; b < 4; b++) data[4 * k + b] = (uint8_t)((t >> (8 * b)) & 0xFFu);
    }
    return dxl_sync_write(out, cap, DXL_ADDR_GOAL_POSITION, DXL_LEN_POSITION, j->ids, data, 2);
}

size_t dxl_read_present_positions(uint8_t *out, size_t cap, const dxl_joints_t *j)
{
    return dxl_sync_read(out, cap, DXL_ADDR_PRESENT_POSITION, DXL_LEN_POSITION, j->ids, 2);
}

int dxl_present_position_from_status(const dxl_joints_t *j, const uint8_t *buf, size_t len, int *joint,
                                     float *rad, uint8_t *error)
{
    uint8_t id, p[8];
    size_t n;
    int r = dxl_parse_status(buf, len, &id, error, p, sizeof(p), &n);
    if (r <= 0) return r;
    if (n != 4) return -1;
    uint32_t t = (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
    *joint = id == j->ids[0] ? 0 : (id == j->ids[1] ? 1 : -1);
    *rad = *joint >= 0 ? dxl_ticks_to_rad(j, *joint, (int32_t)t) : 0.0f;
    return r;
}
