/*
 * memcosim multirotor: a point-mass multirotor with a cascaded position -> velocity
 * controller, velocity / acceleration / yaw-rate limits, roll and pitch from the commanded
 * acceleration, and a rotary-wing propulsion power model. The equations, their order of
 * evaluation and the sources of the parameters are in readme.md beside this file;
 * reference.py there implements the same equations independently in Python.
 */
#include <math.h>
#include <stddef.h>

#include "fmu_model.h"

#define G0 9.80665 /* standard gravity (m/s^2) */
#define PI 3.14159265358979323846

static const VarKind KINDS[N_REALS] = {
    VAR_INPUT,      VAR_INPUT,      VAR_INPUT,      VAR_INPUT,      /* setpoint */
    VAR_OUTPUT,     VAR_OUTPUT,     VAR_OUTPUT,                     /* position */
    VAR_OUTPUT,     VAR_OUTPUT,     VAR_OUTPUT,                     /* velocity */
    VAR_OUTPUT,     VAR_OUTPUT,     VAR_OUTPUT,                     /* acceleration */
    VAR_OUTPUT,     VAR_OUTPUT,     VAR_OUTPUT,                     /* attitude */
    VAR_OUTPUT,     VAR_OUTPUT,     VAR_OUTPUT,                     /* attitude rates */
    VAR_OUTPUT,     VAR_OUTPUT,     VAR_OUTPUT,                     /* power, energy, kappa */
    VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,  /* start */
    VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,  /* limits */
    VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,  /* yaw limit, gains */
    VAR_PARAMETER,                                                  /* h */
    VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,  /* power model */
    VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,
    VAR_CALCULATED,                                                 /* hover power */
    VAR_OUTPUT,     VAR_OUTPUT,     VAR_OUTPUT,                     /* air velocity */
    VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,                  /* steady wind */
    VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,                  /* gust amplitude */
    VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,                  /* gust timing */
    VAR_PARAMETER,  VAR_PARAMETER,  VAR_PARAMETER,                  /* drag, thrust loss */
    VAR_PARAMETER                                                   /* vertical drag */
};

static const char *const NAMES[N_REALS] = {
    "x_sp", "y_sp", "z_sp", "yaw_sp",
    "x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az",
    "roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate",
    "power", "energy", "thrust_ratio",
    "x0", "y0", "z0", "yaw0",
    "v_max_xy", "v_max_z", "a_max_xy", "a_max_z", "yaw_rate_max",
    "k_pos", "k_vel", "k_yaw", "h_internal",
    "mass", "air_density", "rotor_radius", "rotor_solidity", "rotor_speed",
    "profile_drag_coeff", "induced_power_factor", "fuselage_drag_ratio",
    "hover_power",
    "w_n", "w_e", "w_d",
    "wind_n", "wind_e", "wind_d", "gust_n", "gust_e", "gust_d",
    "gust_start", "gust_length", "gust_repeat", "drag_coeff", "thrust_loss", "thrust_loss_start",
    "drag_coeff_z"
};

VarKind model_var_kind(unsigned int vr) { return vr < N_REALS ? KINDS[vr] : VAR_UNKNOWN; }

const char *model_var_name(unsigned int vr) { return vr < N_REALS ? NAMES[vr] : "?"; }

void model_set_defaults(ModelData *m) {
    double *r = m->r;
    unsigned int i;
    for (i = 0; i < N_REALS; i++) {
        r[i] = 0.0;
    }
    r[VR_Z_SP] = -10.0;
    r[VR_Z0] = -10.0;
    r[VR_V_MAX_XY] = 2.0;
    r[VR_V_MAX_Z] = 1.0;
    r[VR_A_MAX_XY] = 2.0;
    r[VR_A_MAX_Z] = 2.0;
    r[VR_YAW_RATE_MAX] = PI / 2.0;
    r[VR_K_POS] = 1.0;
    r[VR_K_VEL] = 4.0;
    r[VR_K_YAW] = 2.0;
    r[VR_H_INTERNAL] = 0.001;
    r[VR_MASS] = 20.0 / G0; /* W = 20 N */
    r[VR_AIR_DENSITY] = 1.225;
    r[VR_ROTOR_RADIUS] = 0.4;
    r[VR_ROTOR_SOLIDITY] = 0.05;
    r[VR_ROTOR_SPEED] = 300.0;
    r[VR_PROFILE_DRAG_COEFF] = 0.012;
    r[VR_INDUCED_POWER_FACTOR] = 0.1;
    r[VR_FUSELAGE_DRAG_RATIO] = 0.6;
    r[VR_GUST_LENGTH] = 1.0;
    r[VR_DRAG_COEFF] = 0.4;
    r[VR_DRAG_COEFF_Z] = 0.1;
    m->start_time = 0.0;
    m->n_substeps = 0;
}

static int positive(double v) { return isfinite(v) && v > 0.0; }

const char *model_check_parameters(const ModelData *m) {
    const double *r = m->r;
    unsigned int i;
    for (i = 0; i < N_REALS; i++) {
        if ((KINDS[i] == VAR_PARAMETER || KINDS[i] == VAR_INPUT) && !isfinite(r[i])) {
            return "a parameter or input is not finite (NaN or infinite)";
        }
    }
    if (!positive(r[VR_V_MAX_XY])) return "v_max_xy must be > 0";
    if (!positive(r[VR_V_MAX_Z])) return "v_max_z must be > 0";
    if (!positive(r[VR_A_MAX_XY])) return "a_max_xy must be > 0";
    if (!positive(r[VR_A_MAX_Z]) || r[VR_A_MAX_Z] >= G0)
        return "a_max_z must be > 0 and below standard gravity (9.80665 m/s2)";
    if (!positive(r[VR_YAW_RATE_MAX])) return "yaw_rate_max must be > 0";
    if (!positive(r[VR_K_POS])) return "k_pos must be > 0";
    if (!positive(r[VR_K_VEL])) return "k_vel must be > 0";
    if (!positive(r[VR_K_YAW])) return "k_yaw must be > 0";
    if (!positive(r[VR_H_INTERNAL]) || r[VR_H_INTERNAL] > 0.1)
        return "h_internal must be in (0, 0.1] s";
    if (r[VR_K_VEL] * r[VR_H_INTERNAL] > 1.0 || r[VR_K_POS] * r[VR_H_INTERNAL] > 1.0 ||
        r[VR_K_YAW] * r[VR_H_INTERNAL] > 1.0)
        return "k_pos, k_vel and k_yaw times h_internal must each be <= 1";
    if (!(r[VR_DRAG_COEFF] >= 0.0)) return "drag_coeff must be >= 0";
    if (!(r[VR_DRAG_COEFF_Z] >= 0.0)) return "drag_coeff_z must be >= 0";
    /* the speed limits' proof (readme.md, "Why the limits hold exactly") needs it */
    if ((r[VR_K_VEL] + r[VR_DRAG_COEFF]) * r[VR_H_INTERNAL] > 1.0 ||
        (r[VR_K_VEL] + r[VR_DRAG_COEFF_Z]) * r[VR_H_INTERNAL] > 1.0)
        return "(k_vel + drag_coeff) and (k_vel + drag_coeff_z) times h_internal must be <= 1";
    if (!positive(r[VR_MASS])) return "mass must be > 0";
    if (!positive(r[VR_AIR_DENSITY])) return "air_density must be > 0";
    if (!positive(r[VR_ROTOR_RADIUS])) return "rotor_radius must be > 0";
    if (!positive(r[VR_ROTOR_SOLIDITY]) || r[VR_ROTOR_SOLIDITY] > 1.0)
        return "rotor_solidity must be in (0, 1]";
    if (!positive(r[VR_ROTOR_SPEED])) return "rotor_speed must be > 0";
    if (!(r[VR_PROFILE_DRAG_COEFF] >= 0.0)) return "profile_drag_coeff must be >= 0";
    if (!(r[VR_INDUCED_POWER_FACTOR] >= 0.0)) return "induced_power_factor must be >= 0";
    if (!(r[VR_FUSELAGE_DRAG_RATIO] >= 0.0)) return "fuselage_drag_ratio must be >= 0";
    if (!positive(r[VR_GUST_LENGTH])) return "gust_length must be > 0 s";
    if (!(r[VR_GUST_REPEAT] == 0.0 || r[VR_GUST_REPEAT] >= 2.0 * r[VR_GUST_LENGTH]))
        return "gust_repeat must be 0 (one gust) or >= 2 gust_length";
    if (!(r[VR_GUST_START] >= 0.0)) return "gust_start must be >= 0 s";
    if (!(r[VR_THRUST_LOSS_START] >= 0.0)) return "thrust_loss_start must be >= 0 s";
    if (!(r[VR_THRUST_LOSS] >= 0.0 && r[VR_THRUST_LOSS] < 1.0))
        return "thrust_loss must be in [0, 1)";
    return NULL;
}

/* Wrap an angle to [-pi, pi). */
static double wrap_pi(double a) {
    a = fmod(a + PI, 2.0 * PI);
    if (a < 0.0) {
        a += 2.0 * PI;
    }
    return a - PI;
}

static double clamp(double v, double limit) {
    if (v > limit) return limit;
    if (v < -limit) return -limit;
    return v;
}

/* Scale (x, y) down to Euclidean norm <= limit, keeping its direction. */
static void limit_norm(double *x, double *y, double limit) {
    double n = sqrt(*x * *x + *y * *y);
    if (n > limit) {
        double s = limit / n;
        *x *= s;
        *y *= s;
    }
}

/* Electrical-free propulsion power (W) at horizontal airspeed vh, vertical air-relative velocity
 * vz (NED) and
 * thrust ratio kappa = |thrust| / weight; see readme.md, "Propulsion power". */
static double propulsion_power(const ModelData *m, double vh, double vz, double kappa) {
    double v2 = vh * vh;
    double v0 = m->induced_velocity;
    double x = v2 / (2.0 * v0 * v0 * kappa);
    double profile = m->blade_profile_power * (1.0 + 3.0 * v2 / (m->tip_speed * m->tip_speed));
    double induced = m->induced_power * kappa * sqrt(kappa) / sqrt(sqrt(1.0 + x * x) + x);
    double parasite = 0.5 * m->flat_plate_area * m->r[VR_AIR_DENSITY] * v2 * vh;
    double climb = vz < 0.0 ? -m->weight * vz : 0.0;
    return profile + induced + parasite + climb;
}

/* Roll and pitch of a multirotor whose thrust produces acceleration (ax, ay, az) (NED). */
static void attitude_from_acceleration(double ax, double ay, double az, double yaw, double *roll,
                                       double *pitch) {
    double c = cos(yaw), s = sin(yaw);
    double a_forward = c * ax + s * ay;
    double a_right = -s * ax + c * ay;
    double lift = G0 - az; /* > 0 since |az| <= a_max_z < g */
    *pitch = atan2(-a_forward, lift);
    *roll = atan2(a_right, sqrt(a_forward * a_forward + lift * lift));
}

static double thrust_ratio(double ax, double ay, double az) {
    double fz = az - G0;
    return sqrt(ax * ax + ay * ay + fz * fz) / G0;
}

/* The discrete 1-cosine gust's shape factor at time tau after its start, in [0, 1]:
 * (1 - cos(pi tau / L)) / 2 for 0 <= tau <= 2 L, else 0 (readme.md, "Disturbances"). */
static double gust_shape(double tau, double length) {
    if (tau < 0.0 || tau > 2.0 * length) return 0.0;
    return 0.5 * (1.0 - cos(PI * tau / length));
}

/* Air velocity (NED) at time t: steady wind plus the (repeated) gust. */
static void air_velocity(const ModelData *m, double t, double w[3]) {
    const double *r = m->r;
    double tau = t - r[VR_GUST_START], s;
    if (r[VR_GUST_REPEAT] > 0.0 && tau > 0.0) {
        tau = fmod(tau, r[VR_GUST_REPEAT]);
    }
    s = gust_shape(tau, r[VR_GUST_LENGTH]);
    w[0] = r[VR_WIND_N] + s * r[VR_GUST_N];
    w[1] = r[VR_WIND_E] + s * r[VR_GUST_E];
    w[2] = r[VR_WIND_D] + s * r[VR_GUST_D];
}

void model_initialize(ModelData *m, double start_time) {
    double *r = m->r;
    double area = PI * r[VR_ROTOR_RADIUS] * r[VR_ROTOR_RADIUS];
    double rho = r[VR_AIR_DENSITY];
    double omega_r = r[VR_ROTOR_SPEED] * r[VR_ROTOR_RADIUS];
    m->weight = r[VR_MASS] * G0;
    m->tip_speed = omega_r;
    m->blade_profile_power =
        r[VR_PROFILE_DRAG_COEFF] / 8.0 * rho * r[VR_ROTOR_SOLIDITY] * area * omega_r * omega_r *
        omega_r;
    m->induced_power =
        (1.0 + r[VR_INDUCED_POWER_FACTOR]) * m->weight * sqrt(m->weight) / sqrt(2.0 * rho * area);
    m->induced_velocity = sqrt(m->weight / (2.0 * rho * area));
    m->flat_plate_area = r[VR_FUSELAGE_DRAG_RATIO] * r[VR_ROTOR_SOLIDITY] * area;
    r[VR_HOVER_POWER] = m->blade_profile_power + m->induced_power;

    r[VR_X] = r[VR_X0];
    r[VR_Y] = r[VR_Y0];
    r[VR_Z] = r[VR_Z0];
    r[VR_VX] = r[VR_VY] = r[VR_VZ] = 0.0;
    r[VR_AX] = r[VR_AY] = r[VR_AZ] = 0.0;
    r[VR_ROLL] = r[VR_PITCH] = 0.0;
    r[VR_YAW] = wrap_pi(r[VR_YAW0]);
    r[VR_ROLL_RATE] = r[VR_PITCH_RATE] = r[VR_YAW_RATE] = 0.0;
    m->acx = m->acy = m->acz = 0.0;
    air_velocity(m, start_time, &r[VR_W_N]);
    r[VR_THRUST_RATIO] = 1.0;
    r[VR_POWER] = propulsion_power(m, 0.0, 0.0, 1.0);
    r[VR_ENERGY] = 0.0;
    m->start_time = start_time;
    m->n_substeps = 0;
}

double model_time(const ModelData *m) {
    return m->start_time + (double)m->n_substeps * m->r[VR_H_INTERNAL];
}

/* One internal sub-step of length h starting at time t; returns the yaw change. */
static double substep(ModelData *m, double h, double t) {
    double *r = m->r;
    double kp = r[VR_K_POS], kv = r[VR_K_VEL], c = r[VR_DRAG_COEFF], cz = r[VR_DRAG_COEFF_Z];
    double loss = t >= r[VR_THRUST_LOSS_START] ? r[VR_THRUST_LOSS] : 0.0;
    double ax, ay, az, vax, vay, vaz;
    double *w = &r[VR_W_N];
    /* outer loop: position error -> velocity command, limited */
    double vcx = kp * (r[VR_X_SP] - r[VR_X]);
    double vcy = kp * (r[VR_Y_SP] - r[VR_Y]);
    double vcz = clamp(kp * (r[VR_Z_SP] - r[VR_Z]), r[VR_V_MAX_Z]);
    double acx, acy, acz, yaw_rate, kappa;
    limit_norm(&vcx, &vcy, r[VR_V_MAX_XY]);
    /* inner loop: velocity error plus the feed-forward of the drag of the vehicle's own
     * velocity (the wind is not measured) -> acceleration command, limited */
    acx = kv * (vcx - r[VR_VX]) + c * r[VR_VX];
    acy = kv * (vcy - r[VR_VY]) + c * r[VR_VY];
    acz = clamp(kv * (vcz - r[VR_VZ]) + cz * r[VR_VZ], r[VR_A_MAX_Z]);
    limit_norm(&acx, &acy, r[VR_A_MAX_XY]);
    /* disturbances: the thrust falls short by the lost fraction; rotor drag on the
     * air-relative velocity v - w */
    air_velocity(m, t, w);
    vax = r[VR_VX] - w[0];
    vay = r[VR_VY] - w[1];
    vaz = r[VR_VZ] - w[2];
    ax = acx - loss * acx - c * vax;
    ay = acy - loss * acy - c * vay;
    az = acz - loss * (acz - G0) - cz * vaz;
    /* point mass, semi-implicit Euler */
    r[VR_VX] += ax * h;
    r[VR_VY] += ay * h;
    r[VR_VZ] += az * h;
    r[VR_X] += r[VR_VX] * h;
    r[VR_Y] += r[VR_VY] * h;
    r[VR_Z] += r[VR_VZ] * h;
    r[VR_AX] = ax;
    r[VR_AY] = ay;
    r[VR_AZ] = az;
    m->acx = acx;
    m->acy = acy;
    m->acz = acz;
    /* yaw: proportional on the wrapped error, rate limited */
    yaw_rate = clamp(r[VR_K_YAW] * wrap_pi(r[VR_YAW_SP] - r[VR_YAW]), r[VR_YAW_RATE_MAX]);
    r[VR_YAW] = wrap_pi(r[VR_YAW] + yaw_rate * h);
    /* propulsion power and energy, at the air-relative velocity after the update */
    kappa = (1.0 - loss) * thrust_ratio(acx, acy, acz);
    r[VR_THRUST_RATIO] = kappa;
    vax = r[VR_VX] - w[0];
    vay = r[VR_VY] - w[1];
    r[VR_POWER] = propulsion_power(m, sqrt(vax * vax + vay * vay), r[VR_VZ] - w[2], kappa);
    r[VR_ENERGY] += r[VR_POWER] * h;
    return yaw_rate * h;
}

const char *model_do_step(ModelData *m, double step_size) {
    double *r = m->r;
    double h = r[VR_H_INTERNAL];
    double n_real, roll0, pitch0, dyaw = 0.0;
    long long n, i;
    if (!(step_size > 0.0) || !isfinite(step_size)) {
        return "communicationStepSize must be > 0";
    }
    n_real = step_size / h;
    n = llround(n_real);
    if (n < 1 || fabs((double)n - n_real) > 1e-6) {
        return "communicationStepSize must be a whole multiple of h_internal";
    }
    if (!isfinite(r[VR_X_SP]) || !isfinite(r[VR_Y_SP]) || !isfinite(r[VR_Z_SP]) ||
        !isfinite(r[VR_YAW_SP])) {
        return "the setpoint inputs must be finite";
    }
    roll0 = r[VR_ROLL];
    pitch0 = r[VR_PITCH];
    for (i = 0; i < n; i++) {
        dyaw += substep(m, h, m->start_time + (double)(m->n_substeps + i) * h);
    }
    m->n_substeps += n;
    attitude_from_acceleration(m->acx, m->acy, m->acz, r[VR_YAW], &r[VR_ROLL], &r[VR_PITCH]);
    r[VR_ROLL_RATE] = (r[VR_ROLL] - roll0) / step_size;
    r[VR_PITCH_RATE] = (r[VR_PITCH] - pitch0) / step_size;
    r[VR_YAW_RATE] = dyaw / step_size;
    return NULL;
}
