/* The geometry the controller shares between its parts: 3x3 algebra, Rodrigues' formula, a
 * small LU solve and the mirror mount model (controllers/mount.py). */
#include <math.h>
#include <string.h>
#include "geometry.h"

/* ---- small linear algebra ---- */

Mat3 matmul3(const Mat3 *a, const Mat3 *b) {
    Mat3 out;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double sum = 0.0;
            for (int k = 0; k < 3; k++) sum += a->m[i][k] * b->m[k][j];
            out.m[i][j] = sum;
        }
    return out;
}

void matvec3(const Mat3 *a, const double x[3], double out[3]) {
    for (int i = 0; i < 3; i++)
        out[i] = a->m[i][0] * x[0] + a->m[i][1] * x[1] + a->m[i][2] * x[2];
}

double dot3(const double a[3], const double b[3]) {
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

void cross3(const double a[3], const double b[3], double out[3]) {
    double x = a[1] * b[2] - a[2] * b[1], y = a[2] * b[0] - a[0] * b[2],
           z = a[0] * b[1] - a[1] * b[0];
    out[0] = x;
    out[1] = y;
    out[2] = z;
}

Mat3 skew3(const double v[3]) {
    Mat3 out = {{{0.0, -v[2], v[1]}, {v[2], 0.0, -v[0]}, {-v[1], v[0], 0.0}}};
    return out;
}

/* Solves a x = b for n <= 5 unknowns and 2 right-hand sides (LU with partial pivoting, as
 * LAPACK dgesv: the first largest pivot, multipliers scaled by the pivot's reciprocal). a and b
 * are overwritten; b holds x. Returns 0, or -1 for a zero pivot. */
int solve_lu(int n, double a[5][5], double b[5][2]) {
    for (int k = 0; k < n; k++) {
        int p = k;
        for (int i = k + 1; i < n; i++)
            if (fabs(a[i][k]) > fabs(a[p][k])) p = i;
        if (a[p][k] == 0.0) return -1;
        if (p != k) {
            for (int j = 0; j < n; j++) { double t = a[k][j]; a[k][j] = a[p][j]; a[p][j] = t; }
            for (int j = 0; j < 2; j++) { double t = b[k][j]; b[k][j] = b[p][j]; b[p][j] = t; }
        }
        double inverse = 1.0 / a[k][k];
        for (int i = k + 1; i < n; i++) {
            double l = a[i][k] * inverse;
            for (int j = k + 1; j < n; j++) a[i][j] -= l * a[k][j];
            for (int j = 0; j < 2; j++) b[i][j] -= l * b[k][j];
        }
    }
    for (int j = 0; j < 2; j++)
        for (int i = n - 1; i >= 0; i--) {
            double x = b[i][j];
            for (int m = i + 1; m < n; m++) x -= a[i][m] * b[m][j];
            b[i][j] = x / a[i][i];
        }
    return 0;
}

/* ---- geometry: the rough calibration and the mirror mount ---- */

/* cv2.Rodrigues of a rotation vector. */
Mat3 rodrigues(const double r[3]) {
    Mat3 out;
    double theta = sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]);
    if (theta < 2.220446049250313e-16) {
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) out.m[i][j] = i == j ? 1.0 : 0.0;
        return out;
    }
    double c = cos(theta), s = sin(theta), c1 = 1.0 - c, inverse = 1.0 / theta;
    double x = r[0] * inverse, y = r[1] * inverse, z = r[2] * inverse;
    double rrt[3][3] = {{x * x, x * y, x * z}, {x * y, y * y, y * z}, {x * z, y * z, z * z}};
    double rx[3][3] = {{0.0, -z, y}, {z, 0.0, -x}, {-y, x, 0.0}};
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) out.m[i][j] = c * (i == j) + c1 * rrt[i][j] + s * rx[i][j];
    return out;
}

static void mount_normal(const Mount *m, double a, double b, double n[3], double na[3],
                         double nb[3]) {
    double sa = sin(a), ca = cos(a), sb = sin(b), cb = cos(b);
    double v[3] = {sb, -sa * cb, ca * cb}, va[3] = {0.0, -ca * cb, -sa * cb},
           vb[3] = {cb, sa * sb, -ca * sb};
    matvec3(&m->r_m, v, n);
    matvec3(&m->r_m, va, na);
    matvec3(&m->r_m, vb, nb);
}

static void world_beam(const Mount *m, double a, double b, double out[3]) {
    double n[3], na[3], nb[3];
    mount_normal(m, a, b, n, na, nb);
    double dm = dot3(m->d, n), beam[3];
    for (int i = 0; i < 3; i++) beam[i] = m->d[i] - 2.0 * dm * n[i];
    double norm = sqrt(dot3(beam, beam));
    for (int i = 0; i < 3; i++) out[i] = beam[i] / norm;
}

/* dn/dq (3 x 2) in the world. */
static void world_jacobian(const Mount *m, double a, double b, double out[3][2]) {
    double n[3], na[3], nb[3];
    mount_normal(m, a, b, n, na, nb);
    double dm = dot3(m->d, n);
    const double *columns[2] = {na, nb};
    for (int q = 0; q < 2; q++) {
        double dq = dot3(m->d, columns[q]);
        for (int i = 0; i < 3; i++) out[i][q] = -2.0 * (dq * n[i] + dm * columns[q][i]);
    }
}

/* MirrorMount.__post_init__; returns 0, or -1 when the mount has no tilt axis A. */
int mount_init(Mount *m, const double laser[3], const double rotation[3]) {
    double angle = sqrt(dot3(rotation, rotation));
    if (angle < 1e-300) {
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) m->r_m.m[i][j] = i == j ? 1.0 : 0.0;
    } else {
        double k[3] = {rotation[0] / angle, rotation[1] / angle, rotation[2] / angle};
        Mat3 kx = skew3(k), scaled;
        double s = sin(angle), c1 = 1.0 - cos(angle);
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) scaled.m[i][j] = c1 * kx.m[i][j];
        Mat3 square = matmul3(&scaled, &kx);
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                m->r_m.m[i][j] = ((i == j) + s * kx.m[i][j]) + square.m[i][j];
    }
    double norm = sqrt(dot3(laser, laser));
    for (int i = 0; i < 3; i++) m->d[i] = laser[i] / norm;
    double z[3], jac[3][2], axis[3], x[3], y[3];
    world_beam(m, 0.0, 0.0, z);
    world_jacobian(m, 0.0, 0.0, jac);
    double column[3] = {jac[0][0], jac[1][0], jac[2][0]};
    cross3(z, column, axis);
    double length = sqrt(dot3(axis, axis));
    if (!(length > 0.0) || !isfinite(length)) return -1;
    for (int i = 0; i < 3; i++) x[i] = axis[i] / length;
    cross3(z, x, y);
    for (int j = 0; j < 3; j++) {
        m->to_r0.m[0][j] = x[j];
        m->to_r0.m[1][j] = y[j];
        m->to_r0.m[2][j] = z[j];
    }
    return 0;
}

/* MirrorMount.beam and beam_jacobian (R0) at tilts q. */
void mount_beam(const Mount *m, const double q[2], double beam[3], double jac[3][2]) {
    double w[3], wj[3][2];
    world_beam(m, q[0], q[1], w);
    world_jacobian(m, q[0], q[1], wj);
    matvec3(&m->to_r0, w, beam);
    for (int i = 0; i < 3; i++)
        for (int c = 0; c < 2; c++)
            jac[i][c] = m->to_r0.m[i][0] * wj[0][c] + m->to_r0.m[i][1] * wj[1][c] +
                        m->to_r0.m[i][2] * wj[2][c];
}
