/* The rough calibration refined online from the spot's stereo track (controllers/
 * self_calibration.py StereoBeamCalibration): camera poses by Gauss-Newton over a window of
 * frames with each frame's depth along the beam eliminated, and the image Jacobians they give;
 * the noisy regime's seed of the learned-Jacobian controller. */
#ifndef SELF_CALIBRATION_H
#define SELF_CALIBRATION_H

#include "config.h"
#include "geometry.h"

/* What the model starts from: the rough calibration and the mount (not state). */
typedef struct {
    Mat3 rotation[2];          /* 0R_i: camera axes in R0 */
    double centre[2][3];       /* 0t_i: camera centres in R0 (m) */
    double k[2][4];            /* fx, fy, cx, cy (px) */
    const Mount *mount;
    double working_distance;   /* m: the first frame's depth */
} CalibrationModel;

/* add(tilts, spots): a frame with the tilts (rad), their beam (R0) and each image's spot (px),
 * spots[i] = NULL when not seen; a frame with no spot is not added. */
void selfcal_add(SelfCalibration *c, const CalibrationModel *m, const double tilts[2],
                 const double beam[3], const double *spots[2]);

/* ready: enough frames for a refined pose. */
int selfcal_ready(const SelfCalibration *c);

/* refine(noise_px): Gauss-Newton steps on the window; returns 0, or -1 if the normal equations
 * are singular (the model then stays as it was). */
int selfcal_refine(SelfCalibration *c, const CalibrationModel *m, double noise_px);

/* jacobian(tilts): both images' Jacobians (px/rad) from the refined poses; 0 or -1. */
int selfcal_jacobian(const SelfCalibration *c, const CalibrationModel *m, const double tilts[2],
                     double left[2][2], double right[2][2]);

#endif /* SELF_CALIBRATION_H */
