/*
 * A QEMU TCG plugin (plugin API version 1, QEMU 7.2 as in Debian 12's
 * qemu-user) that counts executed guest instructions per translation
 * block: at exit it writes "VADDR COUNT" lines (hex guest address of the
 * block's first instruction, instructions executed in it) and a last
 * "total N" line to the file given as `out=PATH` (default icount.txt).
 * Used by tools/bench/python/neon_icount.py to count the NEON tick's
 * instructions deterministically (docs/benchmarks.md).
 *
 * The declarations below are the few functions of QEMU's
 * include/qemu/qemu-plugin.h this plugin calls (Debian ships no header);
 * the signatures are those of the version-1 API of QEMU 7.2. Later QEMU
 * versions changed the API (the inline counter became per vCPU); where
 * qemu refuses this plugin, it exits with an error and the script stops.
 */
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

typedef uint64_t qemu_plugin_id_t;
struct qemu_plugin_tb;
typedef struct qemu_info_t qemu_info_t;
enum qemu_plugin_op { QEMU_PLUGIN_INLINE_ADD_U64 };
typedef void (*qemu_plugin_vcpu_tb_trans_cb_t)(qemu_plugin_id_t, struct qemu_plugin_tb *);
typedef void (*qemu_plugin_udata_cb_t)(qemu_plugin_id_t, void *);
void qemu_plugin_register_vcpu_tb_trans_cb(qemu_plugin_id_t, qemu_plugin_vcpu_tb_trans_cb_t);
size_t qemu_plugin_tb_n_insns(const struct qemu_plugin_tb *);
uint64_t qemu_plugin_tb_vaddr(const struct qemu_plugin_tb *);
void qemu_plugin_register_vcpu_tb_exec_inline(struct qemu_plugin_tb *, enum qemu_plugin_op, void *, uint64_t);
void qemu_plugin_register_atexit_cb(qemu_plugin_id_t, qemu_plugin_udata_cb_t, void *);

__attribute__((visibility("default"))) int qemu_plugin_version = 1;

/* One record per translated block (a block translated twice has two). */
struct block {
    uint64_t vaddr;
    uint64_t executed;
    struct block *next;
};

static struct block *blocks;
static const char *out_path = "icount.txt";
/* Opened at install, so a path that cannot be written stops qemu at once. */
static FILE *out;

static void on_translate(qemu_plugin_id_t id, struct qemu_plugin_tb *tb) {
    (void)id;
    struct block *b = calloc(1, sizeof *b);
    if (!b) {
        abort();
    }
    b->vaddr = qemu_plugin_tb_vaddr(tb);
    b->next = blocks;
    blocks = b;
    /* Each execution of the block adds its instruction count. */
    qemu_plugin_register_vcpu_tb_exec_inline(tb, QEMU_PLUGIN_INLINE_ADD_U64, &b->executed,
                                             qemu_plugin_tb_n_insns(tb));
}

static void write_counts(qemu_plugin_id_t id, void *unused) {
    (void)id;
    (void)unused;
    FILE *f = out;
    uint64_t total = 0;
    for (struct block *b = blocks; b; b = b->next) {
        if (b->executed) {
            fprintf(f, "%llx %llu\n", (unsigned long long)b->vaddr, (unsigned long long)b->executed);
        }
        total += b->executed;
    }
    fprintf(f, "total %llu\n", (unsigned long long)total);
    if (fclose(f) != 0) {
        perror(out_path);
        _exit(3);
    }
}

__attribute__((visibility("default"))) int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t *info,
                                                                int argc, char **argv) {
    (void)info;
    for (int i = 0; i < argc; i++) {
        if (strncmp(argv[i], "out=", 4) == 0) {
            out_path = argv[i] + 4;
        }
    }
    out = fopen(out_path, "w");
    if (!out) {
        perror(out_path);
        return -1; /* qemu refuses to start */
    }
    qemu_plugin_register_vcpu_tb_trans_cb(id, on_translate);
    qemu_plugin_register_atexit_cb(id, write_counts, NULL);
    return 0;
}
