/*
 * The peer of `viwo decode hi226` in scripts/bench.sh: a plain C decoder of HiPNUC
 * Hi226 0x91 frames (../shared/protocols/hi226.md) that prints the same JSON line per
 * frame, written for this comparison in the way HiPNUC's example decoder works (scan
 * for the sync, check the length and the CRC-16/XMODEM, copy the 0x91 fields out,
 * printf them). HiPNUC's own C decoder cannot be fetched on the development machine;
 * this stands in for it and says so in BENCHMARKS.md.
 *
 * Floats are printed with %.9g (enough digits to give the device's f32 back; viwo
 * prints the shortest such form), so the lines match value for value, not byte for
 * byte. scripts/bench.sh checks that they do.
 *
 *   cc -O2 -o hi226_decode hi226_decode.c && ./hi226_decode cap.bin > out.jsonl
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_FRAME 512

static uint16_t crc_table[256];

static void crc_init(void) {
    for (int i = 0; i < 256; i++) {
        uint16_t c = (uint16_t)(i << 8);
        for (int b = 0; b < 8; b++)
            c = (c & 0x8000) ? (uint16_t)((c << 1) ^ 0x1021) : (uint16_t)(c << 1);
        crc_table[i] = c;
    }
}

static uint16_t crc_update(uint16_t crc, const uint8_t *p, size_t n) {
    while (n--) crc = (uint16_t)((crc << 8) ^ crc_table[((crc >> 8) ^ *p++) & 0xFF]);
    return crc;
}

static float f32_at(const uint8_t *p) {
    float f;
    memcpy(&f, p, 4); /* little-endian host */
    return f;
}

static void print_f32s(FILE *out, const char *key, const uint8_t *p, int n) {
    fprintf(out, "\"%s\":[", key);
    for (int i = 0; i < n; i++) fprintf(out, i ? ",%.9g" : "%.9g", (double)f32_at(p + 4 * i));
    fputs("],", out);
}

int main(int argc, char **argv) {
    if (argc != 2) {
        fprintf(stderr, "usage: %s CAPTURE\n", argv[0]);
        return 2;
    }
    FILE *f = fopen(argv[1], "rb");
    if (!f) {
        perror(argv[1]);
        return 1;
    }
    fseek(f, 0, SEEK_END);
    long size = ftell(f);
    fseek(f, 0, SEEK_SET);
    uint8_t *buf = malloc((size_t)size);
    if (!buf || fread(buf, 1, (size_t)size, f) != (size_t)size) {
        fprintf(stderr, "%s: cannot read\n", argv[1]);
        return 1;
    }
    fclose(f);
    crc_init();
    static char obuf[1 << 16];
    setvbuf(stdout, obuf, _IOFBF, sizeof obuf);
    unsigned long frames = 0, crc_errors = 0, skipped = 0;
    long i = 0;
    while (i + 6 <= size) {
        if (buf[i] != 0x5A || buf[i + 1] != 0xA5) {
            i++;
            skipped++;
            continue;
        }
        uint16_t len = (uint16_t)(buf[i + 2] | buf[i + 3] << 8);
        if (len + 6 > MAX_FRAME) {
            i++;
            skipped++;
            continue;
        }
        if (i + 6 + len > size) break;
        uint16_t crc = crc_update(0, buf + i, 4);
        crc = crc_update(crc, buf + i + 6, len);
        if (crc != (uint16_t)(buf[i + 4] | buf[i + 5] << 8)) {
            crc_errors++;
            i++;
            continue;
        }
        const uint8_t *p = buf + i + 6;
        if (len >= 76 && p[0] == 0x91) {
            uint16_t status = (uint16_t)(p[1] | p[2] << 8);
            uint32_t t;
            memcpy(&t, p + 8, 4);
            fputs("{", stdout);
            print_f32s(stdout, "acc_g", p + 12, 3);
            fprintf(stdout, "\"frame\":%lu,", frames);
            print_f32s(stdout, "gyr_dps", p + 24, 3);
            print_f32s(stdout, "mag_ut", p + 36, 3);
            fprintf(stdout, "\"offset\":%ld,\"payload_len\":%u,\"pressure_pa\":%.9g,", i, len,
                    (double)f32_at(p + 4));
            print_f32s(stdout, "quat_wxyz", p + 60, 4);
            print_f32s(stdout, "rpy_deg", p + 48, 3);
            fprintf(stdout, "\"status\":\"0x%04X\",\"tag\":\"0x91\",\"temp_c\":%d,\"time_ms\":%u}\n",
                    status, (int8_t)p[3], t);
        }
        frames++;
        i += 6 + len;
    }
    fflush(stdout);
    fprintf(stderr, "hi226 %s: %ld bytes, %lu frames, %lu CRC errors, %lu bytes skipped\n", argv[1],
            size, frames, crc_errors, skipped);
    free(buf);
    return 0;
}
