/* Steps a chain of FMI 2.0 Co-Simulation instances for several communication steps in one
 * call, as cosim.run.master.CoSimulation does in Python (Gauss-Seidel): per step and block in
 * data-flow order, the block's incoming transfers (when it reads its inputs in that step), then
 * its fmi2DoStep; after each step, one row of recorded values. The Python master calls this
 * between two events of the loop (a camera frame, a mirror command), so that the plant's steps
 * cost what their FMI calls cost.
 *
 * Values cross as the Python master moves them: read in the source's type, converted to
 * double, converted to the target's type (C's truncation, as numpy's cast). Nothing here
 * allocates; the caller owns every buffer. */
#include <stddef.h>
#include "fmi2Functions.h"

enum { TYPE_REAL = 0, TYPE_INTEGER = 1, TYPE_BOOLEAN = 2 };
enum { CALL_GET = 0, CALL_SET = 1, CALL_DO_STEP = 2 };

typedef struct {
    fmi2Component component;
    fmi2DoStepTYPE *do_step;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2GetIntegerTYPE *get_integer;
    fmi2SetIntegerTYPE *set_integer;
    fmi2GetBooleanTYPE *get_boolean;
    fmi2SetBooleanTYPE *set_boolean;
} ChainBlock;

/* Values of one variable type of one block: read into (or written from) doubles at positions. */
typedef struct {
    int block;
    int type;
    size_t count;
    const fmi2ValueReference *refs;
    const size_t *positions;   /* where each value goes in (comes from) the double buffer */
} ChainGroup;

/* One batched connection: its source groups are read into a double buffer of `width` values,
 * its target groups written from it. */
typedef struct {
    int target_block;
    size_t width;
    const ChainGroup *sources;
    size_t n_sources;
    const ChainGroup *targets;
    size_t n_targets;
} ChainTransfer;

typedef struct {
    long step;      /* the step index (from the first step of the call) that failed */
    int block;
    int call;       /* CALL_GET, CALL_SET or CALL_DO_STEP */
    int type;
    int status;
} ChainFailure;

/* Scratch for one group of typed values: the largest group's count, given by the caller. */
typedef struct {
    fmi2Real *reals;
    fmi2Integer *integers;
    fmi2Boolean *booleans;
} ChainScratch;

static fmi2Status get_group(const ChainBlock *b, const ChainGroup *g, const ChainScratch *s,
                            double *out) {
    size_t i;
    fmi2Status status;
    if (g->type == TYPE_REAL) {
        status = b->get_real(b->component, g->refs, g->count, s->reals);
        for (i = 0; i < g->count; i++) out[g->positions[i]] = s->reals[i];
    } else if (g->type == TYPE_INTEGER) {
        status = b->get_integer(b->component, g->refs, g->count, s->integers);
        for (i = 0; i < g->count; i++) out[g->positions[i]] = (double)s->integers[i];
    } else {
        status = b->get_boolean(b->component, g->refs, g->count, s->booleans);
        for (i = 0; i < g->count; i++) out[g->positions[i]] = (double)s->booleans[i];
    }
    return status;
}

static fmi2Status set_group(const ChainBlock *b, const ChainGroup *g, const ChainScratch *s,
                            const double *in) {
    size_t i;
    if (g->type == TYPE_REAL) {
        for (i = 0; i < g->count; i++) s->reals[i] = in[g->positions[i]];
        return b->set_real(b->component, g->refs, g->count, s->reals);
    }
    if (g->type == TYPE_INTEGER) {
        for (i = 0; i < g->count; i++) s->integers[i] = (fmi2Integer)in[g->positions[i]];
        return b->set_integer(b->component, g->refs, g->count, s->integers);
    }
    for (i = 0; i < g->count; i++) s->booleans[i] = (fmi2Boolean)in[g->positions[i]];
    return b->set_boolean(b->component, g->refs, g->count, s->booleans);
}

static int failed(fmi2Status status, ChainFailure *failure, long step, int block, int call,
                  int type) {
    if (status == fmi2OK || status == fmi2Warning) return 0;
    failure->step = step;
    failure->block = block;
    failure->call = call;
    failure->type = type;
    failure->status = (int)status;
    return 1;
}

static int transfer(const ChainBlock *blocks, const ChainTransfer *t, const ChainScratch *s,
                    double *buffer, ChainFailure *failure, long step) {
    size_t k;
    for (k = 0; k < t->n_sources; k++) {
        const ChainGroup *g = &t->sources[k];
        if (failed(get_group(&blocks[g->block], g, s, buffer), failure, step, g->block,
                   CALL_GET, g->type)) return 1;
    }
    for (k = 0; k < t->n_targets; k++) {
        const ChainGroup *g = &t->targets[k];
        if (failed(set_group(&blocks[g->block], g, s, buffer), failure, step, g->block,
                   CALL_SET, g->type)) return 1;
    }
    return 0;
}

/* Runs up to n_steps steps from step index first_step (time start_time + k * step_size).
 * reads[i * n_blocks + b] says whether block b reads its inputs in step i; rows receives
 * n_steps rows of row_width doubles (column 0 the time after the step, then the recorded
 * groups). Returns the number of steps completed; on a failed call, failure says which. */
__attribute__((visibility("default")))
long chain_advance(const ChainBlock *blocks, int n_blocks,
                   const ChainTransfer *transfers, int n_transfers,
                   const ChainGroup *recorded, int n_recorded,
                   double start_time, double step_size, long first_step, long n_steps,
                   const unsigned char *reads, double *rows, size_t row_width,
                   double *buffer, const ChainScratch *scratch, ChainFailure *failure) {
    long i;
    int b, k;
    for (i = 0; i < n_steps; i++) {
        double t = start_time + (double)(first_step + i) * step_size;
        double *row = rows + (size_t)i * row_width;
        for (b = 0; b < n_blocks; b++) {
            if (reads[(size_t)i * (size_t)n_blocks + (size_t)b]) {
                for (k = 0; k < n_transfers; k++) {
                    if (transfers[k].target_block == b &&
                        transfer(blocks, &transfers[k], scratch, buffer, failure, i)) return i;
                }
            }
            if (failed(blocks[b].do_step(blocks[b].component, t, step_size, fmi2True),
                       failure, i, b, CALL_DO_STEP, 0)) return i;
        }
        row[0] = start_time + (double)(first_step + i + 1) * step_size;
        for (k = 0; k < n_recorded; k++) {
            const ChainGroup *g = &recorded[k];
            if (failed(get_group(&blocks[g->block], g, scratch, row), failure, i, g->block,
                       CALL_GET, g->type)) return i;
        }
    }
    return n_steps;
}
