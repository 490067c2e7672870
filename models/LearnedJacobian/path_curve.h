/* The image path curve of the learned-Jacobian controller: controllers/path.py PathCurve for an
 * open curve of degree 3 (a C2 cubic spline with not-a-knot ends in the marker-index parameter
 * sigma), its closest point with a hint window and a hysteresis margin, its arc length, and its
 * evaluation at a parameter. Same algorithms, same order of operations where it matters. */
#ifndef PATH_CURVE_H
#define PATH_CURVE_H

#include "config.h"

/* What PathCurve.closest returns that the controller uses (ClosestPoint). */
typedef struct {
    double sigma;          /* marker-index parameter of the closest point */
    double s;              /* arc length from sigma = 0 (px) */
    double point[2];       /* the closest point (px) */
    double distance;       /* signed distance (p - point) . normal (px) */
    double ds_dsigma;      /* |r'(sigma)| (px per marker) */
} CurvePoint;

/* The number of distinct points among the first n of pts (consecutive points within 1e-12 of
 * the points' bounding-box diagonal merged), as the curve would interpolate. */
int curve_distinct_points(const double (*pts)[2], int n);

/* Builds the curve through the first n points (2 <= n <= MARKER_COUNT). Returns 0, or -1 when
 * fewer than 2 points are distinct, or -2 when a coefficient is not finite (an overflow). */
int curve_build(PathCurve *curve, const double (*pts)[2], int n);

/* The parameter range is [0, curve_end(curve)] = [0, N - 1]. */
double curve_end(const PathCurve *curve);

/* The closest point to p near hint (PathCurve.closest(p, hint, window=window, margin=margin));
 * scratch holds intervals + 1 gaps and intervals bounds. */
void curve_closest(const PathCurve *curve, const double p[2], double hint, double window,
                   double margin, double *gaps, double *bounds, CurvePoint *out);

/* r(sigma), sigma clipped into the range (PathCurve.evaluate(sigma).point). */
void curve_point(const PathCurve *curve, double sigma, double out[2]);

#endif /* PATH_CURVE_H */
