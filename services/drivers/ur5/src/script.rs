//! The control program the driver uploads to the script port: a loop around the register
//! protocol of `teleop_rtde::control` on the upper register range (24–47, the range for
//! external clients), so that it does not clash with fieldbus adapters on the lower range.
//!
//! It answers 1 (ready) / 2 (done) on `output_int_register_24`, streams servoJ and speedJ
//! every cycle, runs speed stop, servo stop and stopJ synchronously, arms the RTDE input
//! watchdog on the command register, and ends on "stop script".

/// Register offset the program and the driver agree on.
pub const REGISTER_OFFSET: usize = 24;

/// The program text (URScript).
#[must_use]
pub fn control_program() -> String {
    let o = REGISTER_OFFSET;
    format!(
        r#"def teleop_control():
  global reg_offset_int = {o}
  global reg_offset_float = {o}
  global servo_q = get_actual_joint_positions()
  global servo_t = 0.008
  global servo_lookahead = 0.1
  global servo_gain = 300
  global speed_qd = [0, 0, 0, 0, 0, 0]
  global speed_a = 0.5
  global mode = 0
  def reg_f(i):
    return read_input_float_register(i + reg_offset_float)
  end
  def reg_i(i):
    return read_input_integer_register(i + reg_offset_int)
  end
  def answer(v):
    write_output_integer_register(0 + reg_offset_int, v)
  end
  def reg_q():
    return [reg_f(0), reg_f(1), reg_f(2), reg_f(3), reg_f(4), reg_f(5)]
  end
  thread motion_thread():
    while True:
      if mode == 1:
        servoj(servo_q, 0, 0, servo_t, servo_lookahead, servo_gain)
      elif mode == 2:
        speedj(speed_qd, speed_a, servo_t)
      else:
        sync()
      end
    end
  end
  motion = run motion_thread()
  executing = False
  keep_running = True
  answer(1)
  while keep_running:
    cmd = reg_i(0)
    if cmd == 11:
      servo_q = reg_q()
      servo_t = reg_f(8)
      servo_lookahead = reg_f(9)
      servo_gain = reg_f(10)
      mode = 1
      answer(1)
    elif cmd == 9:
      speed_qd = reg_q()
      speed_a = reg_f(6)
      mode = 2
      answer(1)
    elif cmd == 0:
      executing = False
      answer(1)
    elif not executing:
      executing = True
      if cmd == 15 or cmd == 16 or cmd == 34:
        mode = 0
        stopj(reg_f(0))
      elif cmd == 35:
        rtde_set_watchdog("input_int_register_{o}", reg_f(0), "stop")
      elif cmd == 255:
        keep_running = False
      end
      answer(2)
    end
    sync()
  end
  kill motion
  stopj(4.0)
end
"#
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn program_is_one_top_level_definition_using_the_register_protocol() {
        let p = control_program();
        assert!(p.starts_with("def teleop_control():\n") && p.ends_with("\nend\n"));
        assert_eq!(p.lines().filter(|l| *l == "end").count(), 1);
        for needle in [
            "read_input_integer_register",
            "write_output_integer_register",
            "sync()",
            "reg_offset_int = 24",
            "rtde_set_watchdog",
        ] {
            assert!(p.contains(needle), "{needle}");
        }
    }
}
