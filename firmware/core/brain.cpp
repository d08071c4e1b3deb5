#include "brain.h"

#include <math.h>

namespace bikelab {

static const float kPi = 3.14159265358979f;
static const float kGyroRadPerDigit = 0.00875f * kPi / 180.0f;  // L3G4200D at 250 dps
static const float kAccelLsbPerG = 256.0f;                       // ADXL345 full resolution
static const float kDriveAlpha = 0.2f;    // control/driver.py ACCEL_ALPHA
static const float kMarginCounts = 1.5f;  // control/driver.py MARGIN_COUNTS

void Calibration::set_nominal() {
  for (uint8_t i = 0; i < 3; ++i) {
    accel_sensitivity[i] = kAccelLsbPerG;
    accel_bias[i] = 0.0f;
    gyro_bias[i] = 0.0f;
  }
}

float LowPass::update(float x, float alpha) {
  y = primed ? alpha * x + (1.0f - alpha) * y : x;
  primed = true;
  return y;
}

__attribute__((noinline)) void Recip::reset() {
  n = d = __builtin_nanf("");
  r = 0.0f;
}

__attribute__((noinline)) float Recip::div(float num, float den) {
  if (num != n || den != d) { n = num; d = den; r = num / den; }
  return r;
}

void Pid::reset() {
  integral = derivative = prev = last_out = 0.0f;
  has_prev = saturated = false;
  filter_hz_ = filter_dt_ = filter_a_ = 0.0f;
  i_max_.reset();
}

float Pid::update(float y, float y_rate, float feedforward, float dt, const float* v, float lim) {
  float kp = v[P_CONTROLLER_KP_NM_RAD], ki = v[P_CONTROLLER_KI_NM_RAD_S];
  float kd = v[P_CONTROLLER_KD_NM_S_RAD];
  float raw_rate = y_rate;
  prev = y;
  has_prev = true;
  float hz = v[P_CONTROLLER_D_FILTER_HZ];
  if (hz != filter_hz_ || dt != filter_dt_) {  // two divisions, only when the filter changes
    float tau = 1.0f / (2.0f * kPi * hz);
    filter_a_ = dt / (dt + tau);
    filter_hz_ = hz;
    filter_dt_ = dt;
  }
  float a = filter_a_;
  derivative += a * (raw_rate - derivative);
  if (ki > 0.0f) {
    float grow = y * dt;
    bool pushing_out = saturated && ((grow > 0) == (last_out > 0));
    if (!pushing_out) integral += grow;
    float i_max = i_max_.div(v[P_CONTROLLER_INTEGRAL_LIMIT_NM], ki);
    if (integral > i_max) integral = i_max;
    if (integral < -i_max) integral = -i_max;
  } else {
    integral = 0.0f;
  }
  float out = kp * y + ki * integral + kd * derivative + feedforward;
  saturated = fabsf(out) >= lim;
  if (out > lim) out = lim;
  if (out < -lim) out = -lim;
  last_out = out;
  return out;
}

bool TiltCutoff::update(float lean_rad, float dt, float cutoff_deg, float rearm_deg, float hold_s) {
  float lean = fabsf(lean_rad);
  float cutoff = cutoff_deg * (kPi / 180.0f), rearm = rearm_deg * (kPi / 180.0f);
  if (armed) {
    if (lean > cutoff) { armed = false; held_s = 0.0f; }
  } else if (lean < rearm) {
    held_s += dt;
    if (held_s >= hold_s) armed = true;
  } else {
    held_s = 0.0f;
  }
  return armed;
}

void Brain::reset() {
  for (uint8_t i = 0; i < 3; ++i) lp_[i].reset();
  wheel_lp_.reset();
  have_lean_ = have_count_ = false;
  prev_count_ = 0;
  drive_prev_speed_ = drive_change_ = 0.0f;
  for (uint8_t i = 0; i < N_INV; ++i) inv_[i].reset();
  lean_rad = lean_rate_rad_s = wheel_speed_rad_s = torque_nm = 0.0f;
  accel_g[0] = accel_g[1] = 0.0f;
  accel_g[2] = 1.0f;
  armed = true;
  command = BridgeCommand{0, 0, 0};
  est_kind_ = (uint8_t)v_[P_ESTIMATOR_KIND];
  ctl_kind_ = (uint8_t)v_[P_CONTROLLER_KIND];
  pid_.reset();
  cut_.reset();
}

uint8_t Brain::max_pwm() const {
  return (uint8_t)lroundf(255.0f * v_[P_CONTROLLER_OUTPUT_LIMIT_PCT] / 100.0f);
}

BridgeCommand Brain::stop_command() const {
  if ((uint8_t)v_[P_FIRMWARE_STOP_MODE] == FIRMWARE_STOP_MODE_BRAKE) return BridgeCommand{0, 0, 255};
  return BridgeCommand{0, 0, 0};
}

float Brain::estimate(const float* acc_in, const float* gyro, float dt) {
  uint8_t kind = (uint8_t)v_[P_ESTIMATOR_KIND];
  if (kind != est_kind_) {  // a new estimator keeps the lean where it can (as brain.py)
    est_kind_ = kind;
    for (uint8_t i = 0; i < 3; ++i) lp_[i].reset();
  }
  if (kind == ESTIMATOR_KIND_GYRO) {
    if (!have_lean_) { have_lean_ = true; return atan2f(acc_in[1], acc_in[2]); }
    return lean_rad + gyro[0] * dt;
  }
  float alpha_lp = v_[P_ESTIMATOR_ACCEL_LOWPASS_ALPHA];
  float acc[3];
  for (uint8_t i = 0; i < 3; ++i) acc[i] = lp_[i].update(acc_in[i], alpha_lp);
  float acc_angle = atan2f(acc[1], acc[2]);
  if (kind == ESTIMATOR_KIND_GRAVITY) { have_lean_ = true; return acc_angle; }
  if (!have_lean_) { have_lean_ = true; return acc_angle; }
  float predicted = lean_rad + gyro[0] * dt;
  float norm = sqrtf(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2]);
  if (fabsf(norm - 1.0f) <= v_[P_ESTIMATOR_ACCEL_TRUST_WINDOW_G]) {
    float a = v_[P_ESTIMATOR_COMPLEMENTARY_ALPHA];
    return a * predicted + (1.0f - a) * acc_angle;
  }
  return predicted;
}

BridgeCommand Brain::drive(float torque, float wheel_speed, float speed_step) {
  float kt = v_[P_MOTOR_K_T_NM_A], ke = v_[P_MOTOR_K_E_V_S_RAD], r = v_[P_MOTOR_RESISTANCE_OHM];
  float supply = v_[P_MOTOR_BATTERY_V] - v_[P_MOTOR_L298_DROP_V];
  if (supply < 0.0f) supply = 0.0f;
  // The L298 has no current limit: the voltage stays within I_max·R, less a margin of
  // kMarginCounts encoder counts per period of back-EMF, of the back-EMF at the speed
  // expected over the period to come (the last period's encoder speed plus its change per
  // period, low-passed), |V − k_e·ω| ≤ I_max·R − k_e·δ, in drive and in brake
  // (control/driver.py).
  drive_change_ += kDriveAlpha * ((wheel_speed - drive_prev_speed_) - drive_change_);
  drive_prev_speed_ = wheel_speed;
  float bound = v_[P_MOTOR_CURRENT_LIMIT_A] * r - ke * kMarginCounts * speed_step;
  if (bound < 0.0f) bound = 0.0f;
  float over = torque * r * inv_[INV_KT].of(kt);
  if (over > bound) over = bound;
  if (over < -bound) over = -bound;
  float volts = over + ke * (wheel_speed + drive_change_);
  float max_duty = inv_[MAX_DUTY].div(v_[P_CONTROLLER_OUTPUT_LIMIT_PCT], 100.0f);
  float duty = supply > 0.0f ? fabsf(volts) * inv_[INV_SUPPLY].of(supply) : 0.0f;
  if (duty > max_duty) duty = max_duty;
  uint8_t pwm = (uint8_t)lroundf(duty * 255.0f);
  if (pwm == 0) return BridgeCommand{0, 0, 0};
  return volts > 0.0f ? BridgeCommand{1, 0, pwm} : BridgeCommand{0, 1, pwm};
}

BridgeCommand Brain::update(const RawSample& s, float dt) {
  float gyro[1];  // the roll axis (x) alone: the estimators use no other
  bool nominal = (uint8_t)v_[P_ESTIMATOR_ACCEL_CALIBRATION] == ESTIMATOR_ACCEL_CALIBRATION_NOMINAL;
  for (uint8_t i = 0; i < 3; ++i) {
    // factory: the six-position values in EEPROM; nominal: 256 counts/g, no bias.
    float sens = nominal ? kAccelLsbPerG : cal.accel_sensitivity[i];
    float bias = nominal ? 0.0f : cal.accel_bias[i];
    accel_g[i] = ((float)s.accel[i] - bias) * inv_[INV_SENS + i].of(sens);
  }
  gyro[0] = ((float)s.gyro[0] - cal.gyro_bias[0]) * kGyroRadPerDigit;
  lean_rad = estimate(accel_g, gyro, dt);
  lean_rate_rad_s = gyro[0];

  float raw_speed = 0.0f;
  // One count per period (rad/s): the speed estimate's step, the current bound's margin unit.
  float speed_step = (2.0f * kPi) * inv_[INV_CPR_DT].of(v_[P_SENSORS_ENCODER_COUNTS_PER_REV] * dt);
  if (have_count_) {
    int32_t delta = (int32_t)((uint32_t)s.encoder - (uint32_t)prev_count_);
    raw_speed = (float)delta * speed_step;
  }
  prev_count_ = s.encoder;
  have_count_ = true;
  wheel_speed_rad_s = wheel_lp_.update(raw_speed, v_[P_ESTIMATOR_WHEEL_SPEED_ALPHA]);

  bool was_armed = armed;
  armed = cut_.update(lean_rad, dt, v_[P_SAFETY_TILT_CUTOFF_DEG], v_[P_SAFETY_REARM_DEG],
                      v_[P_SAFETY_REARM_HOLD_S]);
  uint8_t kind = (uint8_t)v_[P_CONTROLLER_KIND];
  if (kind != ctl_kind_) { ctl_kind_ = kind; pid_.reset(); torque_nm = 0.0f; }
  if (!armed) {
    if (was_armed) { pid_.reset(); torque_nm = 0.0f; }
    command = BridgeCommand{0, 0, 0};
    return command;
  }
  if (kind == CONTROLLER_KIND_OFF) {
    torque_nm = 0.0f;
    command = BridgeCommand{0, 0, 0};
  } else if (kind == CONTROLLER_KIND_SEED) {
    float c = v_[P_CONTROLLER_SEED_GAIN_PWM_DEG2];
    float deg = lean_rad * (180.0f / kPi);
    torque_nm = c * sinf(lean_rad);
    float want = c * deg * deg;
    uint8_t mp = max_pwm();
    uint8_t pwm = want >= (float)mp ? mp : (uint8_t)lroundf(want);
    if (pwm == 0) command = BridgeCommand{0, 0, 0};
    else command = deg > 0.0f ? BridgeCommand{1, 0, pwm} : BridgeCommand{0, 1, pwm};
  } else {
    float lim = v_[P_MOTOR_K_T_NM_A] * v_[P_MOTOR_CURRENT_LIMIT_A];
    float ff = kind == CONTROLLER_KIND_PID_WHEEL ? v_[P_CONTROLLER_KW_NM_S_RAD] * wheel_speed_rad_s : 0.0f;
    float tau = pid_.update(lean_rad, lean_rate_rad_s, ff, dt, v_, lim);
    torque_nm = tau;
    command = drive(tau, raw_speed, speed_step);  // the bound works from the unfiltered speed
  }
  return command;
}

uint8_t bridge_writes(BridgeCommand prev, BridgeCommand next, PinWrite out[4]) {
  uint8_t n = 0;
  bool pins_change = prev.in1 != next.in1 || prev.in2 != next.in2;
  if (pins_change && prev.pwm != 0) { out[n++] = PinWrite{0, 0}; prev.pwm = 0; }
  if (prev.in1 != next.in1) out[n++] = PinWrite{1, next.in1};
  if (prev.in2 != next.in2) out[n++] = PinWrite{2, next.in2};
  if (prev.pwm != next.pwm) out[n++] = PinWrite{0, next.pwm};
  return n;
}

}  // namespace bikelab
