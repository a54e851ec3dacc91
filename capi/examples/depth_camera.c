/*
 * depth_camera.c: the ctadepth C API end to end, in C99, to copy from. It
 *   1. loads a blob into a static 64-aligned buffer and parses it (what a firmware does at boot,
 *      with the blob in flash instead);
 *   2. sizes everything at compile time from model.h, the blob's sizes as #defines, written by
 *      `ctadepth inspect BLOB --c-header model.h`, and checks them against the parsed model;
 *   3. runs one full inference (every frame offset at once) for the first reference frame;
 *   4. streams the camera: each frame's encoder once, into the arena's cache, and the depth of
 *      each reference frame as soon as it is ready; the same bytes as the full run;
 *   5. shows how errors come back: a status code, its name and the runtime's words.
 *
 * Build (host; see capi/README.md for bare metal):
 *   cargo build --release -p ctadepth-capi
 *   cargo run --release -- inspect model.ctd --c-header model.h
 *   cc -std=c99 -I capi/include -I . capi/examples/depth_camera.c \
 *      target/release/libctadepth_capi.a -lpthread -ldl -lm -o depth_camera
 * Run:
 *   ./depth_camera model.ctd FRAMES.u8 FX,FY,CX,CY
 * FRAMES.u8: camera frames one after the other, each MODEL_FRAME_BYTES of u8 RGB (HEIGHT x WIDTH
 * x 3, interleaved) at the network size; FX,FY,CX,CY: the intrinsics in pixels of that size (a
 * camera of another size: resize the image and scale the intrinsics, capi/README.md
 * "Preprocessing"). CI runs it on tests/fixtures/stream (capi/tests/c_program.rs): its lines
 *   reference R inverse_depth HEX depth HEX poses HEX
 * (FNV-1a 64 of the little-endian bytes) are tests/fixtures/stream/hashes.txt.
 */
#include <inttypes.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "ctadepth.h"
#include "model.h"

/* Everything the library touches lives here: no heap. */
static uint8_t blob[MODEL_BLOB_BYTES] CTADEPTH_ALIGNED(CTADEPTH_BLOB_ALIGN);
static uint8_t arena[MODEL_ARENA_BYTES] CTADEPTH_ALIGNED(MODEL_ARENA_ALIGN);
static uint8_t frame[MODEL_FRAME_BYTES];                        /* the camera's frame buffer */
static uint8_t full_frames[MODEL_FRAME_COUNT][MODEL_FRAME_BYTES]; /* a full run's frames */
static float inverse_depth[MODEL_OUTPUT_FLOATS], depth[MODEL_OUTPUT_FLOATS];
static CtadepthModel model;
static CtadepthStream stream;

/* FNV-1a 64 over the little-endian bytes of `n` 32-bit values. */
static uint64_t fnv1a(const void *values, size_t n) {
    const unsigned char *p = values;
    uint64_t h = 0xcbf29ce484222325u;
    size_t i, j;
    for (i = 0; i < n; i++) {
        uint32_t v;
        memcpy(&v, p + 4 * i, 4);
        for (j = 0; j < 4; j++) {
            h = (h ^ ((v >> (8 * j)) & 0xffu)) * 0x00000100000001b3u;
        }
    }
    return h;
}

static void print_depth(const char *what, uint64_t reference, const CtadepthOutput *out) {
    printf("%sreference %" PRIu64 " inverse_depth %016" PRIx64 " depth %016" PRIx64 " poses %016" PRIx64 "\n", what,
           reference, fnv1a(out->inverse_depth, out->inverse_depth_len), fnv1a(out->depth, out->depth_len),
           fnv1a(out->poses, 6 * out->pose_count));
}

/* Reads camera frame `index` of the file into `dst`. */
static int read_frame(FILE *camera, long index, uint8_t *dst) {
    return fseek(camera, index * (long)MODEL_FRAME_BYTES, SEEK_SET) == 0 &&
           fread(dst, 1, MODEL_FRAME_BYTES, camera) == MODEL_FRAME_BYTES;
}

/* An error: its code's name and the message the call wrote. */
static int fail(const char *call, CtadepthStatus s, const char *message) {
    fprintf(stderr, "%s: %s: %s\n", call, ctadepth_error_name(s), message);
    return 1;
}

int main(int argc, char **argv) {
    static const int32_t offsets[MODEL_FRAME_COUNT] = MODEL_FRAME_OFFSETS;
    char message[256];
    float k[4];
    size_t bytes = 0, align = 0, h = 0, w = 0, i;
    uint64_t reference = 0;
    uint8_t ready = 0;
    CtadepthFrame frames[MODEL_FRAME_COUNT];
    CtadepthOutput out;
    CtadepthStatus s;
    FILE *f, *camera;
    long n;

    if (argc != 4 || sscanf(argv[3], "%f,%f,%f,%f", &k[0], &k[1], &k[2], &k[3]) != 4) {
        fprintf(stderr, "usage: %s BLOB FRAMES.u8 FX,FY,CX,CY\n", argv[0]);
        return 2;
    }
    if (ctadepth_abi_version() != CTADEPTH_ABI_VERSION) {
        fprintf(stderr, "ctadepth.h does not match the linked library\n");
        return 1;
    }

    /* 1. The blob: 64-aligned, valid and unchanged as long as the model is used. */
    f = fopen(argv[1], "rb");
    if (f == NULL || fread(blob, 1, sizeof blob, f) != sizeof blob || fgetc(f) != EOF) {
        fprintf(stderr, "%s is not the blob model.h describes (%u bytes)\n", argv[1], (unsigned)MODEL_BLOB_BYTES);
        return 1;
    }
    fclose(f);
    s = ctadepth_model_parse(blob, sizeof blob, &model, message, sizeof message);
    if (s != CTADEPTH_OK) {
        return fail("ctadepth_model_parse", s, message);
    }

    /* 2. Sizes: the #defines are what the parsed model says (else model.h is stale). */
    ctadepth_model_arena(&model, &bytes, &align);
    ctadepth_model_input_size(&model, &h, &w);
    if (bytes > sizeof arena || MODEL_ARENA_ALIGN % align != 0 || h * w * 3 != MODEL_FRAME_BYTES) {
        fprintf(stderr, "model.h does not describe this blob: regenerate it\n");
        return 1;
    }
    printf("model %zux%zu, arena %zu bytes (%u of them the stream cache), first reference %u after %u frames\n", h,
           w, bytes, (unsigned)MODEL_CACHE_BYTES, (unsigned)MODEL_STREAM_FIRST_REFERENCE,
           (unsigned)MODEL_STREAM_START_FRAMES);

    camera = fopen(argv[2], "rb");
    if (camera == NULL || fseek(camera, 0, SEEK_END) != 0 || (n = ftell(camera)) < 0) {
        fprintf(stderr, "cannot read %s\n", argv[2]);
        return 1;
    }
    n /= (long)MODEL_FRAME_BYTES;

    memset(&out, 0, sizeof out);
    out.inverse_depth = inverse_depth;
    out.inverse_depth_len = MODEL_OUTPUT_FLOATS;
    out.depth = depth;
    out.depth_len = MODEL_OUTPUT_FLOATS;

    /* 3. A full run: the reference frame and every neighbour at once, in any order. */
    reference = MODEL_STREAM_FIRST_REFERENCE;
    for (i = 0; i < MODEL_FRAME_COUNT; i++) {
        if (!read_frame(camera, (long)reference + offsets[i], full_frames[i])) {
            fprintf(stderr, "%s holds too few frames\n", argv[2]);
            return 1;
        }
        frames[i].offset = offsets[i];
        frames[i].rgb = full_frames[i];
        frames[i].len = MODEL_FRAME_BYTES;
    }
    s = ctadepth_run(&model, frames, MODEL_FRAME_COUNT, k, arena, sizeof arena, &out, CTADEPTH_KERNELS_AUTO, NULL,
                     message, sizeof message);
    if (s != CTADEPTH_OK) {
        return fail("ctadepth_run", s, message);
    }
    print_depth("full ", reference, &out);

    /* 4. The camera loop. The stream's cache lives in the arena: the same arena on every call. */
    s = ctadepth_stream_init(&model, &stream);
    if (s != CTADEPTH_OK) {
        return fail("ctadepth_stream_init", s, "");
    }
    for (i = 0; i < (size_t)n; i++) {
        if (!read_frame(camera, (long)i, frame)) {
            return 1;
        }
        /* Every frame, also when its reference is to be skipped. `frame` is copied into the arena:
         * the camera may write its next image into it as soon as this returns. */
        s = ctadepth_stream_encode(&model, &stream, arena, sizeof arena, frame, sizeof frame, CTADEPTH_KERNELS_AUTO,
                                   NULL, NULL, message, sizeof message);
        if (s != CTADEPTH_OK) {
            return fail("ctadepth_stream_encode", s, message);
        }
        ctadepth_stream_ready_reference(&stream, &ready, &reference);
        if (!ready) {
            continue; /* the first MODEL_STREAM_START_FRAMES - 1 frames */
        }
        s = ctadepth_stream_run_reference(&model, &stream, arena, sizeof arena, reference, k, &out,
                                          CTADEPTH_KERNELS_AUTO, NULL, message, sizeof message);
        if (s != CTADEPTH_OK) {
            return fail("ctadepth_stream_run_reference", s, message);
        }
        print_depth("", reference, &out); /* the depth of camera frame `reference` */
    }
    fclose(camera);

    /* 5. Errors: a code and the runtime's words; nothing is written, the stream goes on. */
    s = ctadepth_stream_encode(&model, &stream, arena, sizeof arena, frame, sizeof frame - 1, CTADEPTH_KERNELS_AUTO,
                               NULL, NULL, message, sizeof message);
    printf("error %s: %s\n", ctadepth_error_name(s), message);
    s = ctadepth_stream_run_reference(&model, &stream, arena, sizeof arena, reference + 1, k, &out,
                                      CTADEPTH_KERNELS_AUTO, NULL, message, sizeof message);
    printf("error %s: %s\n", ctadepth_error_name(s), message);
    frames[0].offset = frames[1].offset;
    s = ctadepth_run(&model, frames, MODEL_FRAME_COUNT, k, arena, sizeof arena, &out, CTADEPTH_KERNELS_AUTO, NULL,
                     message, sizeof message);
    printf("error %s: %s\n", ctadepth_error_name(s), message);
    return 0;
}
