/* controllers/self_calibration.py StereoBeamCalibration in C: the same model, the same finite
 * differences, the same Gauss-Newton with the depths eliminated (Schur complement). */
#include <math.h>
#include <string.h>
#include "self_calibration.h"

#define ROTATION_PRIOR 0.35        /* rad: how far the rough camera axes may be off */
#define TRANSLATION_PRIOR 0.005    /* m: how far the rough camera centres may be off */
#define STEP 1e-7                  /* finite-difference step of the parameters (rad, m) */
#define FIRST_ITERATIONS 30
#define LATER_ITERATIONS 2
#define READY_FRAMES 8
#define RECENT_FRAMES 12
#define PARAMETERS 12

typedef struct {
    Mat3 r[2];
    double c[2][3];
} Poses;

static const CalibrationFrame *frame_at(const SelfCalibration *c, int k) {
    return &c->frames[(c->head + k) % CALIBRATION_WINDOW];
}

static CalibrationFrame *frame_at_mut(SelfCalibration *c, int k) {
    return &c->frames[(c->head + k) % CALIBRATION_WINDOW];
}

void selfcal_add(SelfCalibration *c, const CalibrationModel *m, const double tilts[2],
                 const double beam[3], const double *spots[2]) {
    if (!spots[0] && !spots[1]) return;
    double depth = c->count > 0 ? frame_at(c, c->count - 1)->depth : m->working_distance;
    CalibrationFrame *f = &c->frames[(c->head + c->count) % CALIBRATION_WINDOW];
    memset(f, 0, sizeof(*f));
    f->tilts[0] = tilts[0];
    f->tilts[1] = tilts[1];
    memcpy(f->beam, beam, sizeof(f->beam));
    for (int i = 0; i < 2; i++) {
        f->seen[i] = spots[i] ? fmi2True : fmi2False;
        f->points[i][0] = spots[i] ? spots[i][0] : 0.0;
        f->points[i][1] = spots[i] ? spots[i][1] : 0.0;
    }
    f->depth = depth;
    if (c->count < CALIBRATION_WINDOW) c->count++;
    else c->head = (c->head + 1) % CALIBRATION_WINDOW;
}

int selfcal_ready(const SelfCalibration *c) { return c->count >= READY_FRAMES; }

/* _poses: the rough poses moved by the parameters (a rotation vector and a centre shift each). */
static Poses poses(const CalibrationModel *m, const double p[PARAMETERS]) {
    Poses out;
    for (int i = 0; i < 2; i++) {
        Mat3 turn = rodrigues(&p[6 * i]);
        out.r[i] = matmul3(&turn, &m->rotation[i]);
        for (int k = 0; k < 3; k++) out.c[i][k] = m->centre[i][k] + p[6 * i + 3 + k];
    }
    return out;
}

/* _project of one point (R0): [u_L, v_L, u_R, v_R] (px). */
static void project(const CalibrationModel *m, const Poses *ps, const double x[3],
                    double out[4]) {
    for (int i = 0; i < 2; i++) {
        double d[3] = {x[0] - ps->c[i][0], x[1] - ps->c[i][1], x[2] - ps->c[i][2]}, xc[3];
        for (int j = 0; j < 3; j++)
            xc[j] = d[0] * ps->r[i].m[0][j] + d[1] * ps->r[i].m[1][j] + d[2] * ps->r[i].m[2][j];
        out[2 * i] = m->k[i][0] * xc[0] / xc[2] + m->k[i][2];
        out[2 * i + 1] = m->k[i][1] * xc[1] / xc[2] + m->k[i][3];
    }
}

/* Solves a x = b (n <= 12, one right-hand side) by LU with partial pivoting; 0 or -1. */
static int solve12(int n, double a[PARAMETERS][PARAMETERS], double b[PARAMETERS]) {
    for (int k = 0; k < n; k++) {
        int p = k;
        for (int i = k + 1; i < n; i++)
            if (fabs(a[i][k]) > fabs(a[p][k])) p = i;
        if (!(a[p][k] != 0.0) || !isfinite(a[p][k])) return -1;
        if (p != k) {
            for (int j = 0; j < n; j++) { double t = a[k][j]; a[k][j] = a[p][j]; a[p][j] = t; }
            double t = b[k]; b[k] = b[p]; b[p] = t;
        }
        double inverse = 1.0 / a[k][k];
        for (int i = k + 1; i < n; i++) {
            double l = a[i][k] * inverse;
            for (int j = k + 1; j < n; j++) a[i][j] -= l * a[k][j];
            b[i] -= l * b[k];
        }
    }
    for (int i = n - 1; i >= 0; i--) {
        double x = b[i];
        for (int j = i + 1; j < n; j++) x -= a[i][j] * b[j];
        b[i] = x / a[i][i];
    }
    return 0;
}

/* _gauss_newton: one step of the poses with the depths eliminated; updates params and depths. */
static int gauss_newton(double params[PARAMETERS], const CalibrationModel *m,
                        const SelfCalibration *c, double weights[][4], double *depths) {
    static const double prior[PARAMETERS] = {
        1 / (ROTATION_PRIOR * ROTATION_PRIOR), 1 / (ROTATION_PRIOR * ROTATION_PRIOR),
        1 / (ROTATION_PRIOR * ROTATION_PRIOR), 1 / (TRANSLATION_PRIOR * TRANSLATION_PRIOR),
        1 / (TRANSLATION_PRIOR * TRANSLATION_PRIOR), 1 / (TRANSLATION_PRIOR * TRANSLATION_PRIOR),
        1 / (ROTATION_PRIOR * ROTATION_PRIOR), 1 / (ROTATION_PRIOR * ROTATION_PRIOR),
        1 / (ROTATION_PRIOR * ROTATION_PRIOR), 1 / (TRANSLATION_PRIOR * TRANSLATION_PRIOR),
        1 / (TRANSLATION_PRIOR * TRANSLATION_PRIOR), 1 / (TRANSLATION_PRIOR * TRANSLATION_PRIOR)};
    int n = c->count;
    double points[CALIBRATION_WINDOW][3], base[CALIBRATION_WINDOW][4],
        residual[CALIBRATION_WINDOW][4], d_depth[CALIBRATION_WINDOW][4],
        d_params[CALIBRATION_WINDOW][4][PARAMETERS], zz[CALIBRATION_WINDOW],
        pz[CALIBRATION_WINDOW][PARAMETERS], rz[CALIBRATION_WINDOW];
    Poses here = poses(m, params);
    for (int f = 0; f < n; f++) {
        const CalibrationFrame *fr = frame_at(c, f);
        for (int k = 0; k < 3; k++) points[f][k] = depths[f] * fr->beam[k];
        project(m, &here, points[f], base[f]);
        for (int i = 0; i < 4; i++)
            residual[f][i] = (base[f][i] - fr->points[i / 2][i % 2]) * weights[f][i];
    }
    for (int j = 0; j < PARAMETERS; j++) {
        double shifted[PARAMETERS];
        memcpy(shifted, params, sizeof(shifted));
        shifted[j] += STEP;
        Poses moved = poses(m, shifted);
        for (int f = 0; f < n; f++) {
            double p[4];
            project(m, &moved, points[f], p);
            for (int i = 0; i < 4; i++) d_params[f][i][j] = (p[i] - base[f][i]) * weights[f][i] / STEP;
        }
    }
    for (int f = 0; f < n; f++) {
        const CalibrationFrame *fr = frame_at(c, f);
        double x[3], p[4];
        for (int k = 0; k < 3; k++) x[k] = points[f][k] + STEP * fr->beam[k];
        project(m, &here, x, p);
        zz[f] = 0.0;
        rz[f] = 0.0;
        for (int i = 0; i < 4; i++) {
            d_depth[f][i] = (p[i] - base[f][i]) * weights[f][i] / STEP;
            zz[f] += d_depth[f][i] * d_depth[f][i];
        }
        zz[f] += 1e-12;
        for (int j = 0; j < PARAMETERS; j++) {
            pz[f][j] = 0.0;
            for (int i = 0; i < 4; i++) pz[f][j] += d_params[f][i][j] * d_depth[f][i];
        }
        for (int i = 0; i < 4; i++) rz[f] += d_depth[f][i] * residual[f][i];
    }
    double normal[PARAMETERS][PARAMETERS], gradient[PARAMETERS];
    for (int j = 0; j < PARAMETERS; j++) {
        for (int k = 0; k < PARAMETERS; k++) {
            double full = 0.0, reduced = 0.0;
            for (int f = 0; f < n; f++) {
                for (int i = 0; i < 4; i++) full += d_params[f][i][j] * d_params[f][i][k];
                reduced += pz[f][j] * pz[f][k] * (1 / zz[f]);
            }
            normal[j][k] = full - reduced + (j == k ? prior[j] : 0.0);
        }
        double full = 0.0, reduced = 0.0;
        for (int f = 0; f < n; f++) {
            for (int i = 0; i < 4; i++) full += d_params[f][i][j] * residual[f][i];
            reduced += pz[f][j] * (rz[f] / zz[f]);
        }
        gradient[j] = full - reduced + prior[j] * params[j];
    }
    if (solve12(PARAMETERS, normal, gradient) != 0) return -1;
    double step[PARAMETERS];
    for (int j = 0; j < PARAMETERS; j++) {
        step[j] = -gradient[j];
        if (!isfinite(step[j])) return -1;
    }
    for (int j = 0; j < PARAMETERS; j++) params[j] = params[j] + step[j];
    for (int f = 0; f < n; f++) {
        double pzs = 0.0;
        for (int j = 0; j < PARAMETERS; j++) pzs += pz[f][j] * step[j];
        depths[f] = depths[f] - (rz[f] + pzs) / zz[f];
    }
    return 0;
}

int selfcal_refine(SelfCalibration *c, const CalibrationModel *m, double noise_px) {
    if (c->count < 4) return 0;
    int iterations = LATER_ITERATIONS;
    if (!c->started) {
        iterations = FIRST_ITERATIONS;
        c->started = fmi2True;
    }
    double weights[CALIBRATION_WINDOW][4], depths[CALIBRATION_WINDOW], params[PARAMETERS];
    double weight = 1.0 / fmax(noise_px, 1e-3);
    for (int f = 0; f < c->count; f++) {
        const CalibrationFrame *fr = frame_at(c, f);
        for (int i = 0; i < 4; i++) weights[f][i] = (fr->seen[i / 2] ? 1.0 : 0.0) * weight;
        depths[f] = fr->depth;
    }
    memcpy(params, c->params, sizeof(params));
    for (int k = 0; k < iterations; k++) {
        double before[PARAMETERS];
        memcpy(before, params, sizeof(before));
        if (gauss_newton(params, m, c, weights, depths) != 0) return -1;
        double largest = 0.0;
        for (int j = 0; j < PARAMETERS; j++) largest = fmax(largest, fabs(params[j] - before[j]));
        if (largest < 1e-9) break;
    }
    for (int f = 0; f < c->count; f++)
        if (!isfinite(depths[f])) return -1;
    memcpy(c->params, params, sizeof(params));
    for (int f = 0; f < c->count; f++) frame_at_mut(c, f)->depth = depths[f];
    return 0;
}

/* pixels(at): the spot on the beam at tilts `at`, its depth from the local linear fit. */
static void pixels(const CalibrationModel *m, const Poses *ps, const double coef[3],
                   const double tilts[2], const double at[2], double out[4]) {
    double depth = coef[0] + ((at[0] - tilts[0]) * coef[1] + (at[1] - tilts[1]) * coef[2]);
    double beam[3], jac[3][2], x[3];
    mount_beam(m->mount, at, beam, jac);
    for (int k = 0; k < 3; k++) x[k] = depth * beam[k];
    project(m, ps, x, out);
}

int selfcal_jacobian(const SelfCalibration *c, const CalibrationModel *m, const double tilts[2],
                     double left[2][2], double right[2][2]) {
    int recent = c->count < RECENT_FRAMES ? c->count : RECENT_FRAMES;
    double a[5][5] = {{0}}, b[5][2] = {{0}};
    for (int f = c->count - recent; f < c->count; f++) {
        const CalibrationFrame *fr = frame_at(c, f);
        double row[3] = {1.0, fr->tilts[0] - tilts[0], fr->tilts[1] - tilts[1]};
        for (int i = 0; i < 3; i++) {
            for (int j = 0; j < 3; j++) a[i][j] += row[i] * row[j];
            b[i][0] += row[i] * fr->depth;
        }
    }
    a[1][1] += 1e-6;
    a[2][2] += 1e-6;
    if (solve_lu(3, a, b) != 0) return -1;
    double coef[3] = {b[0][0], b[1][0], b[2][0]}, h = 1e-6;
    Poses ps = poses(m, c->params);
    for (int q = 0; q < 2; q++) {
        double plus[2] = {tilts[0] + (q == 0 ? h : 0.0), tilts[1] + (q == 1 ? h : 0.0)};
        double minus[2] = {tilts[0] - (q == 0 ? h : 0.0), tilts[1] - (q == 1 ? h : 0.0)};
        double p[4], n[4];
        pixels(m, &ps, coef, tilts, plus, p);
        pixels(m, &ps, coef, tilts, minus, n);
        for (int i = 0; i < 2; i++) {
            left[i][q] = (p[i] - n[i]) / (2 * h);
            right[i][q] = (p[2 + i] - n[2 + i]) / (2 * h);
        }
    }
    for (int i = 0; i < 2; i++)
        for (int q = 0; q < 2; q++)
            if (!isfinite(left[i][q]) || !isfinite(right[i][q])) return -1;
    return 0;
}
