/* dxl_tool: dxl.c's packets for the byte comparison with the Dynamixel SDK (tests/firmware).
 * One request per stdin line, one hex line out:
 *   W <addr> <len> <id> <hexdata> [<id> <hexdata> ...]   SYNC_WRITE
 *   R <addr> <len> <id> [<id> ...]                        SYNC_READ
 *   S <id> <error> <hexparams|->                          status packet
 *   G <rad0> <rad1>                                       the joints' Goal Position SYNC_WRITE
 *   P <hexpacket>                                         parse a status packet: "id error hexparams"
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "dxl.h"

static size_t unhex(const char *s, uint8_t *out, size_t cap)
{
    size_t n = 0;
    if (!strcmp(s, "-")) return 0;
    while (s[0] && s[1] && n < cap) {
        unsigned v;
        if (sscanf(s, "%2x", &v) != 1) break;
        out[n++] = (uint8_t)v;
        s += 2;
    }
    return n;
}

static void hex(const uint8_t *b, size_t n)
{
    for (size_t i = 0; i < n; i++) printf("%02x", b[i]);
    printf("\n");
}

int main(void)
{
    char line[4096];
    dxl_joints_t j;
    dxl_joints_default(&j);
    while (fgets(line, sizeof(line), stdin)) {
        char *tok[300];
        int nt = 0;
        for (char *t = strtok(line, " \n"); t && nt < 300; t = strtok(NULL, " \n")) tok[nt++] = t;
        if (!nt) continue;
        uint8_t out[DXL_MAX_PACKET * 2], ids[64], data[DXL_MAX_PACKET];
        size_t n = 0;
        if (tok[0][0] == 'W' && nt >= 3) {
            uint16_t addr = (uint16_t)atoi(tok[1]), len = (uint16_t)atoi(tok[2]);
            size_t k = 0;
            for (int i = 3; i + 1 < nt && k < 64; i += 2, k++) {
                ids[k] = (uint8_t)atoi(tok[i]);
                unhex(tok[i + 1], data + k * len, len);
            }
            n = dxl_sync_write(out, sizeof(out), addr, len, ids, data, k);
        } else if (tok[0][0] == 'R' && nt >= 3) {
            size_t k = 0;
            for (int i = 3; i < nt && k < 64; i++) ids[k++] = (uint8_t)atoi(tok[i]);
            n = dxl_sync_read(out, sizeof(out), (uint16_t)atoi(tok[1]), (uint16_t)atoi(tok[2]), ids, k);
        } else if (tok[0][0] == 'S' && nt == 4) {
            size_t np = unhex(tok[3], data, sizeof(data));
            n = dxl_status(out, sizeof(out), (uint8_t)atoi(tok[1]), (uint8_t)atoi(tok[2]), data, np);
        } else if (tok[0][0] == 'G' && nt == 3) {
            float rad[2] = {strtof(tok[1], NULL), strtof(tok[2], NULL)};
            n = dxl_write_goal_positions(out, sizeof(out), &j, rad);
        } else if (tok[0][0] == 'P' && nt == 2) {
            uint8_t pkt[DXL_MAX_PACKET * 2], id, err, params[DXL_MAX_PACKET];
            size_t np = 0, plen = unhex(tok[1], pkt, sizeof(pkt));
            int r = dxl_parse_status(pkt, plen, &id, &err, params, sizeof(params), &np);
            if (r <= 0) {
                printf("error %d\n", r);
            } else {
                printf("%u %u ", id, err);
                hex(params, np);
            }
            fflush(stdout);
            continue;
        }
        if (n == 0) printf("error\n");
        else hex(out, n);
        fflush(stdout);
    }
    return 0;
}
