/* The image path curve: controllers/path.py PathCurve (open, degree 3) in C. Each function names
 * the Python it follows; the order of floating-point operations is kept where it can matter. */
#include <math.h>
#include <string.h>
#include "path_curve.h"

#define DUPLICATE_RTOL 1e-12     /* _DUPLICATE_RTOL */
#define ARC_RTOL 1e-10           /* _ARC_RTOL */
#define ARC_ATOL 1e-14           /* _ARC_ATOL */
#define ARC_MAX_DEPTH 50         /* _ARC_MAX_DEPTH */
#define ARC_MAX_PIECES 256       /* pieces per level of the adaptive quadrature at most */
#define CUSP_RTOL 1e-12          /* _CUSP_RTOL */
#define MAX_CANDIDATES 16        /* _MAX_CANDIDATES */
#define NEWTON_ITERATIONS 100

/* numpy.polynomial.legendre.leggauss(8) and (4), as repr() prints them */
static const double GL8_X[8] = {-0.9602898564975362, -0.7966664774136267, -0.525532409916329,
                                -0.18343464249564978, 0.18343464249564978, 0.525532409916329,
                                0.7966664774136267, 0.9602898564975362};
static const double GL8_W[8] = {0.10122853629037706, 0.22238103445337443, 0.3137066458778869,
                                0.36268378337836166, 0.36268378337836166, 0.3137066458778869,
                                0.22238103445337443, 0.10122853629037706};
static const double GL4_X[4] = {-0.8611363115940526, -0.33998104358485626, 0.33998104358485626,
                                0.8611363115940526};
static const double GL4_W[4] = {0.34785484513745357, 0.6521451548625464, 0.6521451548625464,
                                0.34785484513745357};

/* ---- points ---- */

/* np.ptp over the first n points, then hypot: the bounding-box diagonal. */
static double bounding_diagonal(const double (*pts)[2], int n) {
    double lo[2] = {pts[0][0], pts[0][1]}, hi[2] = {pts[0][0], pts[0][1]};
    for (int i = 1; i < n; i++)
        for (int a = 0; a < 2; a++) {
            if (pts[i][a] < lo[a]) lo[a] = pts[i][a];
            if (pts[i][a] > hi[a]) hi[a] = pts[i][a];
        }
    return hypot(hi[0] - lo[0], hi[1] - lo[1]);
}

/* _distinct_points (open curve): keep[i] when point i is farther than tol from point i - 1. */
static int distinct(const double (*pts)[2], int n, double (*kept)[2], double *knots) {
    double tol = DUPLICATE_RTOL * bounding_diagonal(pts, n);
    int m = 0;
    for (int i = 0; i < n; i++) {
        if (i > 0 && !(hypot(pts[i][0] - pts[i - 1][0], pts[i][1] - pts[i - 1][1]) > tol))
            continue;
        if (kept) {
            kept[m][0] = pts[i][0];
            kept[m][1] = pts[i][1];
            knots[m] = (double)i;
        }
        m++;
    }
    if (kept && m > 1) knots[m - 1] = (double)(n - 1);  /* the domain stays [0, N - 1] */
    return m;
}

int curve_distinct_points(const double (*pts)[2], int n) {
    return n < 1 ? 0 : distinct(pts, n, NULL, NULL);
}

/* ---- the spline: scipy.interpolate.CubicSpline(knots, pts, bc_type="not-a-knot") ---- */

/* LAPACK dgtsv (the tridiagonal solve scipy.linalg.solve_banded((1, 1), ...) calls), two
 * right-hand sides; returns 0, or -1 on a zero pivot. dl, d, du are overwritten. */
static int gtsv(int n, double *dl, double *d, double *du, double (*b)[2]) {
    for (int i = 0; i + 1 < n; i++) {
        if (fabs(d[i]) >= fabs(dl[i])) {
            if (d[i] == 0.0) return -1;
            double fact = dl[i] / d[i];
            d[i + 1] = d[i + 1] - fact * du[i];
            for (int j = 0; j < 2; j++) b[i + 1][j] = b[i + 1][j] - fact * b[i][j];
            if (i + 2 < n) dl[i] = 0.0;
        } else {
            double fact = d[i] / dl[i];
            d[i] = dl[i];
            double temp = d[i + 1];
            d[i + 1] = du[i] - fact * temp;
            if (i + 2 < n) {
                dl[i] = du[i + 1];
                du[i + 1] = -fact * dl[i];
            }
            du[i] = temp;
            for (int j = 0; j < 2; j++) {
                temp = b[i][j];
                b[i][j] = b[i + 1][j];
                b[i + 1][j] = temp - fact * b[i + 1][j];
            }
        }
    }
    if (d[n - 1] == 0.0) return -1;
    for (int j = 0; j < 2; j++) {
        b[n - 1][j] = b[n - 1][j] / d[n - 1];
        if (n > 1) b[n - 2][j] = (b[n - 2][j] - du[n - 2] * b[n - 1][j]) / d[n - 2];
        for (int i = n - 3; i >= 0; i--)
            b[i][j] = (b[i][j] - du[i] * b[i + 1][j] - dl[i] * b[i + 2][j]) / d[i];
    }
    return 0;
}

/* A dense 3x3 solve with partial pivoting (the n = 3 parabola); returns 0 or -1. */
static int solve3(double a[3][3], double (*b)[2]) {
    for (int k = 0; k < 3; k++) {
        int p = k;
        for (int i = k + 1; i < 3; i++)
            if (fabs(a[i][k]) > fabs(a[p][k])) p = i;
        if (a[p][k] == 0.0) return -1;
        if (p != k) {
            for (int j = 0; j < 3; j++) { double t = a[k][j]; a[k][j] = a[p][j]; a[p][j] = t; }
            for (int j = 0; j < 2; j++) { double t = b[k][j]; b[k][j] = b[p][j]; b[p][j] = t; }
        }
        double inverse = 1.0 / a[k][k];
        for (int i = k + 1; i < 3; i++) {
            double l = a[i][k] * inverse;
            for (int j = k + 1; j < 3; j++) a[i][j] -= l * a[k][j];
            for (int j = 0; j < 2; j++) b[i][j] -= l * b[k][j];
        }
    }
    for (int j = 0; j < 2; j++)
        for (int i = 2; i >= 0; i--) {
            double x = b[i][j];
            for (int m = i + 1; m < 3; m++) x -= a[i][m] * b[m][j];
            b[i][j] = x / a[i][i];
        }
    return 0;
}

/* The slopes s_i = r'(knot_i) of the not-a-knot spline (CubicSpline.__init__). */
static int spline_slopes(int n, const double *x, const double (*y)[2], double (*s)[2]) {
    double dx[MARKER_COUNT], slope[MARKER_COUNT][2];
    for (int i = 0; i + 1 < n; i++) {
        dx[i] = x[i + 1] - x[i];
        for (int a = 0; a < 2; a++) slope[i][a] = (y[i + 1][a] - y[i][a]) / dx[i];
    }
    if (n == 2) {  /* both ends (1, slope[0]): a straight line */
        for (int a = 0; a < 2; a++) s[0][a] = s[1][a] = slope[0][a];
        return 0;
    }
    if (n == 3) {  /* not-a-knot at both ends is one condition: the parabola */
        double m[3][3] = {{1.0, 1.0, 0.0}, {dx[1], 2 * (dx[0] + dx[1]), dx[0]}, {0.0, 1.0, 1.0}};
        for (int a = 0; a < 2; a++) {
            s[0][a] = 2 * slope[0][a];
            s[1][a] = 3 * (dx[0] * slope[1][a] + dx[1] * slope[0][a]);
            s[2][a] = 2 * slope[1][a];
        }
        return solve3(m, s);
    }
    double dl[MARKER_COUNT], d[MARKER_COUNT], du[MARKER_COUNT];
    for (int i = 1; i + 1 < n; i++) {
        d[i] = 2 * (dx[i - 1] + dx[i]);
        du[i] = dx[i - 1];          /* row i, column i + 1 */
        dl[i - 1] = dx[i];          /* row i, column i - 1 */
        for (int a = 0; a < 2; a++)
            s[i][a] = 3 * (dx[i] * slope[i - 1][a] + dx[i - 1] * slope[i][a]);
    }
    double first = x[2] - x[0], last = x[n - 1] - x[n - 3];
    d[0] = dx[1];
    du[0] = first;
    d[n - 1] = dx[n - 3];
    dl[n - 2] = last;
    for (int a = 0; a < 2; a++) {
        s[0][a] = ((dx[0] + 2 * first) * dx[1] * slope[0][a] + dx[0] * dx[0] * slope[1][a]) /
                  first;
        s[n - 1][a] = (dx[n - 2] * dx[n - 2] * slope[n - 3][a] +
                       (2 * last + dx[n - 2]) * dx[n - 3] * slope[n - 2][a]) / last;
    }
    return gtsv(n, dl, d, du, s);
}

/* numpy's x**p for the small integer powers of PathCurve._grid (pow for p > 2 as np.power). */
static double power(double x, int p) {
    return p == 0 ? 1.0 : p == 1 ? x : p == 2 ? x * x : pow(x, (double)p);
}

/* PathCurve._grid for one segment and axis: sum_m c_m w^p_m u^p_m over k + 1 coefficients. */
static double grid(const double *c, int k, double w, double u) {
    double sum = 0.0;
    for (int m = 0; m <= k; m++) {
        int p = k - m;
        sum += c[m] * power(w, p) * power(u, p);
    }
    return sum;
}

/* Horner, descending powers (_poly, _horner). */
static double horner(const double *c, int k, double t) {
    double value = c[0];
    for (int m = 1; m <= k; m++) value = value * t + c[m];
    return value;
}

static double speed_at(const PathCurve *curve, int seg, double t) {
    return hypot(horner(curve->d1[seg][0], 2, t), horner(curve->d1[seg][1], 2, t));
}

/* PathCurve._arc for one interval: adaptive Gauss-Legendre, the pieces of each level in the
 * order numpy holds them (the bad pieces' left halves, then their right halves). At most
 * ARC_MAX_PIECES pieces per level: beyond that a level is accepted as it is (bounded work). */
static double arc(const PathCurve *curve, int seg, double ta, double tb) {
    double lo[ARC_MAX_PIECES], hi[ARC_MAX_PIECES], next_lo[ARC_MAX_PIECES],
        next_hi[ARC_MAX_PIECES];
    int bad[ARC_MAX_PIECES];
    double total = 0.0, atol = ARC_ATOL * curve->size;
    int pieces = 1;
    lo[0] = ta;
    hi[0] = tb;
    for (int depth = 0; depth < ARC_MAX_DEPTH && pieces > 0; depth++) {
        int n_bad = 0;
        double level[ARC_MAX_PIECES];
        int all_ok = 1;
        for (int k = 0; k < pieces; k++) {
            double half = 0.5 * (hi[k] - lo[k]), mid = lo[k] + half, i8 = 0.0, i4 = 0.0;
            for (int q = 0; q < 8; q++) i8 += speed_at(curve, seg, mid + half * GL8_X[q]) * GL8_W[q];
            for (int q = 0; q < 4; q++) i4 += speed_at(curve, seg, mid + half * GL4_X[q]) * GL4_W[q];
            i8 *= half;
            i4 *= half;
            level[k] = i8;
            int ok = fabs(i8 - i4) <= ARC_RTOL * fabs(i8) + atol || depth == ARC_MAX_DEPTH - 1 ||
                     2 * (n_bad + 1) > ARC_MAX_PIECES;
            bad[k] = !ok;
            if (!ok) n_bad++;
            all_ok &= ok;
        }
        if (all_ok && depth == 0) return level[0];
        for (int k = 0; k < pieces; k++)
            if (!bad[k]) total += level[k];
        int m = 0;
        for (int k = 0; k < pieces; k++)
            if (bad[k]) { next_lo[m] = lo[k]; next_hi[m] = lo[k] + 0.5 * (hi[k] - lo[k]); m++; }
        for (int k = 0; k < pieces; k++)
            if (bad[k]) { next_lo[m] = lo[k] + 0.5 * (hi[k] - lo[k]); next_hi[m] = hi[k]; m++; }
        pieces = m;
        memcpy(lo, next_lo, sizeof(double) * (size_t)m);
        memcpy(hi, next_hi, sizeof(double) * (size_t)m);
    }
    return total;
}

/* PathCurve._arc_scalar: one Gauss-Legendre pair, the adaptive rule if they disagree. */
static double arc_scalar(const PathCurve *curve, int seg, double ta, double tb) {
    double half = 0.5 * (tb - ta), mid = ta + half, i8 = 0.0, i4 = 0.0;
    for (int q = 0; q < 8; q++) i8 += GL8_W[q] * speed_at(curve, seg, mid + half * GL8_X[q]);
    for (int q = 0; q < 4; q++) i4 += GL4_W[q] * speed_at(curve, seg, mid + half * GL4_X[q]);
    i8 = half * i8;
    i4 = half * i4;
    if (fabs(i8 - i4) <= ARC_RTOL * fabs(i8) + ARC_ATOL * curve->size) return i8;
    return arc(curve, seg, ta, tb);
}

/* PathCurve._build_samples: sample intervals, chords, sagitta bounds, arc-length table. */
static void build_samples(PathCurve *c) {
    const int k = SAMPLES_PER_SEGMENT;
    int j = 0;
    for (int seg = 0; seg < c->segments; seg++) {
        double w = c->breaks[seg + 1] - c->breaks[seg];
        double half = 0.5 / k * w;
        for (int q = 0; q < k; q++, j++) {
            double u = (double)q / k;
            c->ta[j] = u * w;
            c->tb[j] = ((double)(q + 1) / k) * w;
            c->iv_sigma[j] = c->breaks[seg] + c->ta[j];
            c->sx[j] = grid(c->r[seg][0], 3, w, u);
            c->sy[j] = grid(c->r[seg][1], 3, w, u);
            /* sagitta: h^2/8 max|r''| from the Taylor series of r'' about the midpoint */
            double mid = (q + 0.5) / k;
            double bound = 0.0 + hypot(grid(c->d2[seg][0], 1, w, mid), grid(c->d2[seg][1], 1, w,
                                                                             mid)) * 1.0 / 1;
            bound += hypot(c->d3[seg][0], c->d3[seg][1]) * half / 1;
            c->sagitta[j] = bound * (half * half) / 2.0;
        }
    }
    int last = c->segments - 1;
    double w_last = c->breaks[last + 1] - c->breaks[last];
    c->iv_sigma[j] = c->breaks[c->segments];
    c->sx[j] = grid(c->r[last][0], 3, w_last, 1.0);
    c->sy[j] = grid(c->r[last][1], 3, w_last, 1.0);
    for (int i = 0; i < c->intervals; i++) {
        c->dx[i] = c->sx[i + 1] - c->sx[i];
        c->dy[i] = c->sy[i + 1] - c->sy[i];
        double dd = c->dx[i] * c->dx[i] + c->dy[i] * c->dy[i];
        c->inv_dd[i] = dd > 0 ? 1.0 / dd : 0.0;
    }
    /* _interval_arcs: GL8 on the grid, the adaptive rule where GL8 and GL4 disagree */
    c->s_table[0] = 0.0;
    j = 0;
    for (int seg = 0; seg < c->segments; seg++) {
        double w = c->breaks[seg + 1] - c->breaks[seg], half = 0.5 / k * w;
        for (int q = 0; q < k; q++, j++) {
            double i8 = 0.0, i4 = 0.0;
            for (int g = 0; g < 12; g++) {
                double x = g < 8 ? GL8_X[g] : GL4_X[g - 8];
                double u = ((double)q + 0.5 + 0.5 * x) / k;
                double v = hypot(grid(c->d1[seg][0], 2, w, u), grid(c->d1[seg][1], 2, w, u));
                if (g < 8) i8 += v * GL8_W[g];
                else i4 += v * GL4_W[g - 8];
            }
            i8 *= half;
            i4 *= half;
            if (fabs(i8 - i4) > ARC_RTOL * i8 + ARC_ATOL * c->size)
                i8 = arc(c, seg, c->ta[j], c->tb[j]);
            c->s_table[j + 1] = c->s_table[j] + i8;
        }
    }
    c->length = c->s_table[c->intervals];
    double span = c->breaks[c->segments] - c->breaks[0];
    c->cusp_speed = CUSP_RTOL * c->length / span;
}

static int finite_curve(const PathCurve *c) {
    for (int seg = 0; seg < c->segments; seg++)
        for (int a = 0; a < 2; a++)
            for (int m = 0; m < 4; m++)
                if (!isfinite(c->r[seg][a][m])) return 0;
    for (int i = 0; i <= c->intervals; i++)
        if (!isfinite(c->sx[i]) || !isfinite(c->sy[i]) || !isfinite(c->s_table[i])) return 0;
    for (int i = 0; i < c->intervals; i++)
        if (!isfinite(c->sagitta[i]) || !isfinite(c->inv_dd[i])) return 0;
    return isfinite(c->cusp_speed) && isfinite(c->size);
}

int curve_build(PathCurve *c, const double (*pts)[2], int n) {
    double kept[MARKER_COUNT][2], slopes[MARKER_COUNT][2];
    if (n < 2 || n > MARKER_COUNT) return -1;
    int m = distinct(pts, n, kept, c->breaks);
    if (m < 2) return -1;
    c->points = m;
    c->segments = m - 1;
    c->intervals = SAMPLES_PER_SEGMENT * c->segments;
    c->size = bounding_diagonal((const double (*)[2])kept, m);
    if (spline_slopes(m, c->breaks, (const double (*)[2])kept, slopes) != 0) return -2;
    /* CubicHermiteSpline's coefficients, then PathCurve._derivative_coefficients */
    for (int seg = 0; seg < c->segments; seg++) {
        double dx = c->breaks[seg + 1] - c->breaks[seg];
        for (int a = 0; a < 2; a++) {
            double slope = (kept[seg + 1][a] - kept[seg][a]) / dx;
            double t = (slopes[seg][a] + slopes[seg + 1][a] - 2 * slope) / dx;
            double *r = c->r[seg][a];
            r[0] = t / dx;
            r[1] = (slope - slopes[seg][a]) / dx - t;
            r[2] = slopes[seg][a];
            r[3] = kept[seg][a];
            c->d1[seg][a][0] = r[0] * 3;
            c->d1[seg][a][1] = r[1] * 2;
            c->d1[seg][a][2] = r[2] * 1;
            c->d2[seg][a][0] = c->d1[seg][a][0] * 2;
            c->d2[seg][a][1] = c->d1[seg][a][1] * 1;
            c->d3[seg][a] = c->d2[seg][a][0] * 1;
        }
    }
    build_samples(c);
    return finite_curve(c) ? 0 : -2;
}

double curve_end(const PathCurve *curve) { return curve->breaks[curve->segments]; }

/* ---- evaluation ---- */

/* _check_sigma (clipped into the range) and _locate: segment and local t. */
static void locate(const PathCurve *c, double sigma, int *seg, double *t) {
    double lo = c->breaks[0], hi = c->breaks[c->segments];
    if (sigma < lo) sigma = lo;
    if (sigma > hi) sigma = hi;
    /* searchsorted(breaks, sigma, side="right") - 1, clipped to [0, segments - 1] */
    int count = 0;
    while (count <= c->segments && c->breaks[count] <= sigma) count++;
    int s = count - 1;
    if (s < 0) s = 0;
    if (s > c->segments - 1) s = c->segments - 1;
    *seg = s;
    *t = sigma - c->breaks[s];
}

void curve_point(const PathCurve *c, double sigma, double out[2]) {
    int seg;
    double t;
    locate(c, sigma, &seg, &t);
    out[0] = horner(c->r[seg][0], 3, t);
    out[1] = horner(c->r[seg][1], 3, t);
}

/* ---- closest point ---- */

/* _stationarity: f = (r - p).r' and |r - p|^2 (with_slope: f' instead of |r - p|^2). */
static void stationarity(const PathCurve *c, int seg, double t, double px, double py,
                         int with_slope, double *f, double *g) {
    double ex = horner(c->r[seg][0], 3, t) - px, ey = horner(c->r[seg][1], 3, t) - py;
    double x1 = horner(c->d1[seg][0], 2, t), y1 = horner(c->d1[seg][1], 2, t);
    *f = ex * x1 + ey * y1;
    if (!with_slope)
        *g = ex * ex + ey * ey;
    else
        *g = x1 * x1 + y1 * y1 + ex * horner(c->d2[seg][0], 1, t) +
             ey * horner(c->d2[seg][1], 1, t);
}

/* _newton: the root of f in (lo, hi), f(lo) < 0 < f(hi); Newton with a bisection safeguard. */
static double newton(const PathCurve *c, int seg, double lo, double hi, double px, double py) {
    double t = 0.5 * (lo + hi), tol = 1e-12 * (hi - lo), step_old = hi - lo;
    for (int k = 0; k < NEWTON_ITERATIONS; k++) {
        double f, df;
        stationarity(c, seg, t, px, py, 1, &f, &df);
        if (f == 0.0) return t;
        if (f < 0.0) lo = t;
        else hi = t;
        double t_new = df > 0.0 ? t - f / df : lo - 1.0;
        if (!(lo <= t_new && t_new <= hi) || fabs(2.0 * f) > fabs(step_old * df))
            t_new = 0.5 * (lo + hi);
        step_old = fabs(t_new - t);
        t = t_new;
        if (step_old <= tol) break;
    }
    return t;
}

/* _refine: the closest point of one sample interval (local t, distance). */
static void refine(const PathCurve *c, int j, double px, double py, double *t_best,
                   double *distance) {
    int seg = j / SAMPLES_PER_SEGMENT;
    double ta = c->ta[j], tb = c->tb[j], fa, da, fb, db;
    stationarity(c, seg, ta, px, py, 0, &fa, &da);
    stationarity(c, seg, tb, px, py, 0, &fb, &db);
    double bt = ta, bd = da;
    if (!(da <= db)) { bt = tb; bd = db; }
    if (fa < 0.0 && 0.0 < fb) {
        double t = newton(c, seg, ta, tb, px, py), f, d;
        stationarity(c, seg, t, px, py, 0, &f, &d);
        if (d < bd) { bt = t; bd = d; }
    }
    *t_best = bt;
    *distance = sqrt(bd);
}

typedef struct {
    int found;
    double distance, t;
    int interval;
} Candidate;

/* _search over the intervals with in_window(j) == inside: the best closer than upper. */
static Candidate search(const PathCurve *c, const double *gaps, const double *bounds,
                        double h, double window, int inside, double upper, double px,
                        double py) {
    Candidate best = {0, upper, 0.0, 0};
    int order[MAX_CANDIDATES], count = 0, any = 0;
    double least = INFINITY;
    for (int j = 0; j < c->intervals; j++) {
        int in = c->iv_sigma[j + 1] >= h - window && c->iv_sigma[j] <= h + window;
        if (in != inside) continue;
        double g = gaps[j] < gaps[j + 1] ? gaps[j] : gaps[j + 1];  /* np.minimum */
        if (!any || g < least) least = g;
        any = 1;
    }
    if (!any) return best;
    double threshold = least < upper ? least : upper;   /* min(upper, least) */
    for (int j = 0; j < c->intervals; j++) {
        int in = c->iv_sigma[j + 1] >= h - window && c->iv_sigma[j] <= h + window;
        if (in != inside || !(bounds[j] <= threshold)) continue;
        /* keep the MAX_CANDIDATES smallest bounds in order (ties: the lower index first) */
        int at = count;
        while (at > 0 && bounds[order[at - 1]] > bounds[j]) at--;
        if (at >= MAX_CANDIDATES) continue;
        int last = count < MAX_CANDIDATES ? count : MAX_CANDIDATES - 1;
        for (int m = last; m > at; m--) order[m] = order[m - 1];
        order[at] = j;
        if (count < MAX_CANDIDATES) count++;
    }
    double best_distance = upper;
    for (int m = 0; m < count; m++) {
        int j = order[m];
        if (bounds[j] >= best_distance) break;
        double t, distance;
        refine(c, j, px, py, &t, &distance);
        if (distance < best_distance) {
            best.found = 1;
            best.distance = distance;
            best.t = t;
            best.interval = j;
            best_distance = distance;
        }
    }
    return best;
}

/* _at_window_edge (open curve): t is an interval end where the window cuts the curve. */
static int at_window_edge(const PathCurve *c, double h, double window, double t, int j) {
#define IN_WINDOW(i) (c->iv_sigma[(i) + 1] >= h - window && c->iv_sigma[(i)] <= h + window)
    if (t == c->ta[j]) return j > 0 && !IN_WINDOW(j - 1);
    if (t == c->tb[j]) return j < c->intervals - 1 && !IN_WINDOW(j + 1);
    return 0;
#undef IN_WINDOW
}

void curve_closest(const PathCurve *c, const double p[2], double hint, double window,
                   double margin, double *gaps, double *bounds, CurvePoint *out) {
    double px = p[0], py = p[1];
    /* _distance_bounds */
    for (int j = 0; j <= c->intervals; j++) {
        double ex = px - c->sx[j], ey = py - c->sy[j];
        gaps[j] = hypot(ex, ey);
        if (j == c->intervals) break;
        double u = (ex * c->dx[j] + ey * c->dy[j]) * c->inv_dd[j];
        u = u < 0.0 ? 0.0 : u > 1.0 ? 1.0 : u;
        bounds[j] = hypot(ex - u * c->dx[j], ey - u * c->dy[j]) - c->sagitta[j];
    }
    double lo = c->breaks[0], hi = c->breaks[c->segments];
    double h = hint < lo ? lo : hint > hi ? hi : hint;
    Candidate best = search(c, gaps, bounds, h, window, 1, INFINITY, px, py);
    if (!best.found) best = search(c, gaps, bounds, h, window, 0, INFINITY, px, py);
    else {
        int cut = at_window_edge(c, h, window, best.t, best.interval);
        double upper = best.distance - (cut ? 0.0 : margin);
        Candidate other = search(c, gaps, bounds, h, window, 0, upper, px, py);
        if (other.found) best = other;
    }
    /* _closest_point */
    int j = best.interval, seg = j / SAMPLES_PER_SEGMENT;
    double t = best.t;
    double x = horner(c->r[seg][0], 3, t), y = horner(c->r[seg][1], 3, t);
    double x1 = horner(c->d1[seg][0], 2, t), y1 = horner(c->d1[seg][1], 2, t);
    double speed = hypot(x1, y1), tx, ty;
    if (speed <= c->cusp_speed) {  /* the limit direction r'', else r''', else +x */
        double x2 = horner(c->d2[seg][0], 1, t), y2 = horner(c->d2[seg][1], 1, t);
        double dir_x = x2, dir_y = y2;
        if (!(fabs(x2) > 0 || fabs(y2) > 0)) { dir_x = c->d3[seg][0]; dir_y = c->d3[seg][1]; }
        if (!(fabs(dir_x) > 0 || fabs(dir_y) > 0)) { dir_x = 1.0; dir_y = 0.0; }
        double norm = hypot(dir_x, dir_y);
        tx = dir_x / norm;
        ty = dir_y / norm;
    } else {
        tx = x1 / speed;
        ty = y1 / speed;
    }
    out->sigma = c->breaks[seg] + t;
    out->point[0] = x;
    out->point[1] = y;
    out->distance = (py - y) * tx - (px - x) * ty;
    out->ds_dsigma = speed;
    out->s = t == c->tb[j] ? c->s_table[j + 1]
                           : c->s_table[j] + arc_scalar(c, seg, c->ta[j], t);
}
