/*
 * Configuration of the memcosim multirotor FMU: identifier, GUID and variable layout.
 *
 * MODEL_GUID must equal the guid attribute of modelDescription.xml (fmu/build.py checks), and
 * every value reference below must match its ScalarVariable there (tests/fmu check it).
 */
#ifndef MEMCOSIM_MULTIROTOR_CONFIG_H
#define MEMCOSIM_MULTIROTOR_CONFIG_H

#define MODEL_IDENTIFIER multirotor
#define MODEL_GUID "{4e9cf6b8-3fb5-473e-8094-5f94372ea0ac}"

/* Value references of the Real variables (dense, 0..N_REALS-1). */
enum {
    /* inputs: setpoint (NED, metres; yaw in radians) */
    VR_X_SP = 0,
    VR_Y_SP,
    VR_Z_SP,
    VR_YAW_SP,
    /* outputs */
    VR_X, /* 4 */
    VR_Y,
    VR_Z,
    VR_VX,
    VR_VY,
    VR_VZ,
    VR_AX,
    VR_AY,
    VR_AZ,
    VR_ROLL,
    VR_PITCH,
    VR_YAW,
    VR_ROLL_RATE,
    VR_PITCH_RATE,
    VR_YAW_RATE,
    VR_POWER,
    VR_ENERGY,
    VR_THRUST_RATIO, /* 21 */
    /* fixed parameters */
    VR_X0, /* 22 */
    VR_Y0,
    VR_Z0,
    VR_YAW0,
    VR_V_MAX_XY,
    VR_V_MAX_Z,
    VR_A_MAX_XY,
    VR_A_MAX_Z,
    VR_YAW_RATE_MAX,
    VR_K_POS,
    VR_K_VEL,
    VR_K_YAW,
    VR_H_INTERNAL,
    VR_MASS,
    VR_AIR_DENSITY,
    VR_ROTOR_RADIUS,
    VR_ROTOR_SOLIDITY,
    VR_ROTOR_SPEED,
    VR_PROFILE_DRAG_COEFF,
    VR_INDUCED_POWER_FACTOR,
    VR_FUSELAGE_DRAG_RATIO, /* 42 */
    /* calculated parameter */
    VR_HOVER_POWER, /* 43 */
    /* outputs: the air's velocity at the vehicle (NED, last internal sub-step) */
    VR_W_N, /* 44 */
    VR_W_E,
    VR_W_D,
    /* fixed parameters: disturbances (readme.md, "Disturbances") */
    VR_WIND_N, /* 47 */
    VR_WIND_E,
    VR_WIND_D,
    VR_GUST_N,
    VR_GUST_E,
    VR_GUST_D,
    VR_GUST_START,
    VR_GUST_LENGTH,
    VR_GUST_REPEAT,
    VR_DRAG_COEFF,
    VR_THRUST_LOSS,
    VR_THRUST_LOSS_START, /* 58 */
    VR_DRAG_COEFF_Z,      /* 59 */
    N_REALS
};

typedef struct {
    double r[N_REALS];       /* variable values, indexed by value reference */
    /* derived constants (computed on initialization) */
    double weight;           /* W = m g (N) */
    double blade_profile_power; /* P0 (W) */
    double induced_power;    /* Pi (W) */
    double induced_velocity; /* v0, mean rotor induced velocity in hover (m/s) */
    double tip_speed;        /* U_tip = Omega R (m/s) */
    double flat_plate_area;  /* S_FP = d0 s A (m^2) */
    /* last commanded acceleration (NED, m/s^2): the thrust direction, for the attitude */
    double acx, acy, acz;
    /* time: start + n_substeps * h */
    double start_time;
    long long n_substeps;
} ModelData;

#endif
