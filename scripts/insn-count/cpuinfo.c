/*
 * Prints an Arm-format /proc/cpuinfo for the CPU it runs on: the MIDR_EL1 fields (read with mrs,
 * which Linux and qemu-user both emulate for EL0) and the AT_HWCAP / AT_HWCAP2 feature names in the
 * kernel's spelling (arch/arm64/kernel/cpuinfo.c). Run under `qemu-aarch64 -cpu CPU` it writes what
 * that emulated CPU reports, so the file never claims a feature qemu does not give.
 * scripts/arm64_peer_count.sh puts it at ROOT/proc/cpuinfo: qemu-user otherwise shows the guest the
 * host's x86 /proc/cpuinfo, on which ONNX Runtime's CPU detection (pytorch/cpuinfo) crashes.
 *
 * Build: aarch64-linux-gnu-gcc -O2 -static -o cpuinfo cpuinfo.c
 */
#include <stdint.h>
#include <stdio.h>
#include <sys/auxv.h>

#ifndef AT_HWCAP2
#define AT_HWCAP2 26
#endif

static const char *const hwcap[] = {
    "fp",    "asimd", "evtstrm", "aes",      "pmull",   "sha1",  "sha2",  "crc32",
    "atomics", "fphp", "asimdhp", "cpuid",   "asimdrdm", "jscvt", "fcma",  "lrcpc",
    "dcpop", "sha3",  "sm3",     "sm4",      "asimddp", "sha512", "sve",  "asimdfhm",
    "dit",   "uscat", "ilrcpc",  "flagm",    "ssbs",    "sb",    "paca",  "pacg",
};
static const char *const hwcap2[] = {
    "dcpodp", "sve2",   "sveaes", "svepmull", "svebitperm", "svesha3", "svesm4", "flagm2",
    "frint",  "svei8mm", "svef32mm", "svef64mm", "svebf16", "i8mm",   "bf16",   "dgh",
    "rng",    "bti",    "mte",    "ecv",      "afp",        "rpres",   "mte3",   "sme",
};

int main(void) {
    uint64_t midr;
    __asm__ volatile("mrs %0, midr_el1" : "=r"(midr));
    unsigned long h1 = getauxval(AT_HWCAP), h2 = getauxval(AT_HWCAP2);
    printf("processor\t: 0\nBogoMIPS\t: 50.00\nFeatures\t:");
    for (unsigned i = 0; i < sizeof hwcap / sizeof *hwcap; i++) {
        if (h1 >> i & 1) {
            printf(" %s", hwcap[i]);
        }
    }
    for (unsigned i = 0; i < sizeof hwcap2 / sizeof *hwcap2; i++) {
        if (h2 >> i & 1) {
            printf(" %s", hwcap2[i]);
        }
    }
    printf("\nCPU implementer\t: 0x%02x\nCPU architecture: 8\nCPU variant\t: 0x%x\nCPU part\t: 0x%03x\n"
           "CPU revision\t: %u\n\n",
           (unsigned)(midr >> 24 & 0xff), (unsigned)(midr >> 20 & 0xf), (unsigned)(midr >> 4 & 0xfff),
           (unsigned)(midr & 0xf));
    return 0;
}
