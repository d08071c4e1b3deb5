// The robot's brain, as control/ writes it in Python: calibration, low-pass and
// complementary filters, PID with wheel-speed feedback, the torque driver and the tilt
// cutoff. Same parameter names (limits.h) and the same laws, in 32-bit float.
//
//   update(sample, dt) -> BridgeCommand        (raw counts in, L298 pins out)
//
// control/filters.py, pid.py, controllers.py, driver.py, safety.py and brain.py are the
// reference; tests/firmware checks this code against vectors generated from them.
#pragma once
#include <stdint.h>

#include "limits.h"

namespace bikelab {

struct RawSample {
  int16_t accel[3];    // ADXL345 x, y, z counts
  int16_t gyro[3];     // L3G4200D x, y, z counts
  int16_t mag[3];      // HMC5883L in register order x, z, y
  int32_t encoder;     // wheel encoder count relative to the frame
};

// IN1, IN2 and the EN duty, as the document's S1-S4 table reads them (control/hw.py).
struct BridgeCommand {
  uint8_t in1, in2, pwm;
};

struct Calibration {
  float accel_sensitivity[3];  // counts per g
  float accel_bias[3];         // counts
  float gyro_bias[3];          // counts
  void set_nominal();
};

// A quotient of values that seldom change (a parameter, a calibration): the division
// (~500 cycles on the AVR, which has no divide instruction) is done again only when one of
// them changes. of(d) is 1/d (n / d becomes n * r.of(d)); div(n, d) is n/d itself, the
// same float as the division.
struct Recip {
  float n, d, r;
  void reset();  // the first of() or div() divides
  float div(float num, float den);
  float of(float den) { return div(1.0f, den); }
};

// y = a*x + (1-a)*y_prev; the first sample passes straight through.
struct LowPass {
  float y;
  bool primed;
  void reset() { primed = false; y = 0.0f; }
  float update(float x, float alpha);
};

struct Pid {
  float integral, derivative, prev, last_out;
  bool has_prev, saturated;
  float filter_hz_, filter_dt_, filter_a_;  // the D filter's coefficient, kept
  Recip i_max_;  // integral_limit / ki
  void reset();
  // D on the measured rate y_rate (the gyro), low-passed; feedforward joins before the clamp.
  float update(float y, float y_rate, float feedforward, float dt, const float* values,
               float output_limit);
};

struct TiltCutoff {
  bool armed;
  float held_s;
  void reset() { armed = true; held_s = 0.0f; }
  bool update(float lean_rad, float dt, float cutoff_deg, float rearm_deg, float hold_s);
};

class Brain {
 public:
  // values: the robot's parameter array, indexed by ParamIndex; read live every update.
  // Call reset() once the values are set (Robot::begin does).
  explicit Brain(const float* values) : v_(values) { cal.set_nominal(); }
  void reset();
  BridgeCommand update(const RawSample& s, float dt);
  // The duty a stop puts on the bridge (coast or brake, per firmware.stop_mode).
  BridgeCommand stop_command() const;
  uint8_t max_pwm() const;

  Calibration cal;
  float accel_g[3];
  float lean_rad, lean_rate_rad_s, wheel_speed_rad_s, torque_nm;
  bool armed;
  BridgeCommand command;

 private:
  BridgeCommand drive(float torque_nm, float wheel_speed, float speed_step);
  float estimate(const float* accel, const float* gyro, float dt);
  const float* v_;
  LowPass lp_[3], wheel_lp_;
  bool have_lean_, have_count_;
  int32_t prev_count_;
  float drive_prev_speed_;  // the speed drive() was last given
  float drive_change_;      // its change per period, low-passed
  enum { INV_SENS = 0, INV_KT = 3, INV_SUPPLY = 4, INV_CPR_DT = 5, MAX_DUTY = 6, N_INV = 7 };
  // 1/sensitivity x, y, z; 1/k_t; 1/supply; 1/(counts_per_rev·dt); output_limit_pct / 100
  Recip inv_[N_INV];
  uint8_t est_kind_, ctl_kind_;
  Pid pid_;
  TiltCutoff cut_;
};

// Direction changes only through zero duty: the pin writes that take the bridge from
// `prev` to `next`, in order. EN (pwm) goes to 0 before IN1/IN2 change whenever they
// change, and comes up last. Returns the number of writes (at most 4).
struct PinWrite {
  uint8_t pin;  // 0 = EN (duty), 1 = IN1, 2 = IN2
  uint8_t value;
};
uint8_t bridge_writes(BridgeCommand prev, BridgeCommand next, PinWrite out[4]);

}  // namespace bikelab
