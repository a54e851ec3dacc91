/*
 * The ctadepth C API in a bare-metal C image (no OS, no libc, no heap): qemu `virt`, one
 * Cortex-A72, linked against the no_std static library (capi/README.md "Bare metal"). It parses
 * the linked-in blob, streams the linked-in camera frames through a static arena sized by
 * model.h (`ctadepth inspect BLOB --c-header model.h`), prints the first reference's hashes on the
 * UART as `reference R inverse_depth HEX depth HEX poses HEX` (tests/fixtures/stream/hashes.txt)
 * and returns 0 (qemu's exit status, through semihosting) when every call succeeded.
 */
#include <stddef.h>
#include <stdint.h>

#include "ctadepth.h"
#include "model.h"

extern const uint8_t model_blob[], model_blob_end[];
extern const uint8_t camera_frames[], camera_frames_end[];

static uint8_t arena[MODEL_ARENA_BYTES] CTADEPTH_ALIGNED(MODEL_ARENA_ALIGN);
static float inverse_depth[MODEL_OUTPUT_FLOATS], depth[MODEL_OUTPUT_FLOATS];
static CtadepthModel model;
static CtadepthStream stream;

/* The PL011 UART of qemu virt: poll "transmit FIFO full", write the data register. */
static void put(const char *s) {
    volatile uint32_t *const uart = (volatile uint32_t *)0x09000000u;
    for (; *s != '\0'; s++) {
        while (uart[0x18 / 4] & (1u << 5)) {
        }
        uart[0] = (uint32_t)(unsigned char)*s;
    }
}

static void put_u64(uint64_t v, int hex) {
    char buf[24];
    int i = 23;
    unsigned base = hex ? 16u : 10u;
    buf[i] = '\0';
    do {
        buf[--i] = "0123456789abcdef"[v % base];
        v /= base;
    } while (v != 0 || (hex && i > 23 - 16));
    put(buf + i);
}

/* FNV-1a 64 over the little-endian bytes of `n` 32-bit values (this core is little endian). */
static uint64_t fnv1a(const void *values, size_t n) {
    const unsigned char *p = values;
    uint64_t h = 0xcbf29ce484222325u;
    size_t i;
    for (i = 0; i < 4 * n; i++) {
        h = (h ^ p[i]) * 0x00000100000001b3u;
    }
    return h;
}

static int fail(const char *call, CtadepthStatus s, const char *message) {
    put(call);
    put(": ");
    put(ctadepth_error_name(s));
    put(": ");
    put(message);
    put("\n");
    return 1;
}

/* The library calls this on a Rust panic (it does not panic on any blob or input). */
void ctadepth_on_panic(void) {
    put("ctadepth: panic\n");
    for (;;) {
    }
}

int main(void) {
    char message[256];
    size_t bytes = 0, align = 0, frames, i;
    uint64_t reference = 0;
    uint8_t ready = 0;
    CtadepthOutput out = {0};
    CtadepthStatus s;

    if (ctadepth_abi_version() != CTADEPTH_ABI_VERSION) {
        return fail("ctadepth_abi_version", CTADEPTH_OK, "the header does not match the library");
    }
    s = ctadepth_model_parse(model_blob, (size_t)(model_blob_end - model_blob), &model, message, sizeof message);
    if (s != CTADEPTH_OK) {
        return fail("ctadepth_model_parse", s, message);
    }
    ctadepth_model_arena(&model, &bytes, &align);
    if (bytes > sizeof arena || MODEL_ARENA_ALIGN % align != 0) {
        return fail("ctadepth_model_arena", CTADEPTH_ERR_ARENA_TOO_SMALL, "model.h does not describe this blob");
    }
    put("arena ");
    put_u64(bytes, 0);
    put(" bytes, static\n");
    out.inverse_depth = inverse_depth;
    out.inverse_depth_len = MODEL_OUTPUT_FLOATS;
    out.depth = depth;
    out.depth_len = MODEL_OUTPUT_FLOATS;

    s = ctadepth_stream_init(&model, &stream);
    if (s != CTADEPTH_OK) {
        return fail("ctadepth_stream_init", s, "");
    }
    frames = (size_t)(camera_frames_end - camera_frames) / MODEL_FRAME_BYTES;
    for (i = 0; i < frames && i < MODEL_STREAM_START_FRAMES; i++) {
        s = ctadepth_stream_encode(&model, &stream, arena, sizeof arena, camera_frames + i * MODEL_FRAME_BYTES,
                                   MODEL_FRAME_BYTES, CTADEPTH_KERNELS_AUTO, NULL, NULL, message, sizeof message);
        if (s != CTADEPTH_OK) {
            return fail("ctadepth_stream_encode", s, message);
        }
        ctadepth_stream_ready_reference(&stream, &ready, &reference);
    }
    if (!ready) {
        return fail("ctadepth_stream_ready_reference", CTADEPTH_OK, "too few frames");
    }
    {
        /* The stream fixture's camera (tests/fixtures/stream/intrinsics.txt), at the network size. */
        const float k[4] = {INTRINSICS};
        s = ctadepth_stream_run_reference(&model, &stream, arena, sizeof arena, reference, k, &out,
                                          CTADEPTH_KERNELS_AUTO, NULL, message, sizeof message);
    }
    if (s != CTADEPTH_OK) {
        return fail("ctadepth_stream_run_reference", s, message);
    }
    put("reference ");
    put_u64(reference, 0);
    put(" inverse_depth ");
    put_u64(fnv1a(out.inverse_depth, out.inverse_depth_len), 1);
    put(" depth ");
    put_u64(fnv1a(out.depth, out.depth_len), 1);
    put(" poses ");
    put_u64(fnv1a(out.poses, 6 * out.pose_count), 1);
    put("\n");
    return 0;
}
