/* Shared geometry of the controller: 3x3 algebra, Rodrigues' formula, a small LU solve and the
 * mirror mount model (controllers/mount.py MirrorMount). */
#ifndef GEOMETRY_H
#define GEOMETRY_H

/* A 3x3 matrix, row-major (a struct: C99 cannot pass const 2-D arrays cleanly). */
typedef struct { double m[3][3]; } Mat3;

Mat3 matmul3(const Mat3 *a, const Mat3 *b);
void matvec3(const Mat3 *a, const double x[3], double out[3]);
double dot3(const double a[3], const double b[3]);
void cross3(const double a[3], const double b[3], double out[3]);
Mat3 skew3(const double v[3]);

/* Solves a x = b for n <= 5 unknowns and 2 right-hand sides (LU with partial pivoting, as
 * LAPACK dgesv); a and b are overwritten, b holds x. Returns 0, or -1 for a zero pivot. */
int solve_lu(int n, double a[5][5], double b[5][2]);

/* cv2.Rodrigues of a rotation vector (bit for bit on the cases tested). */
Mat3 rodrigues(const double r[3]);

/* controllers/mount.py MirrorMount. */
typedef struct {
    Mat3 r_m;       /* mirror frame M in the world */
    double d[3];    /* unit incoming laser */
    Mat3 to_r0;     /* world -> R0 */
} Mount;

/* MirrorMount.__post_init__; returns 0, or -1 when the mount has no tilt axis A. */
int mount_init(Mount *m, const double laser[3], const double rotation[3]);

/* MirrorMount.beam and beam_jacobian (R0) at tilts q. */
void mount_beam(const Mount *m, const double q[2], double beam[3], double jac[3][2]);

#endif /* GEOMETRY_H */
