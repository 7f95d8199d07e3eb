//! The rig's safety layer: its limits and [`Safety`], the pure struct with the rules (clamp,
//! watchdog, speed limit, latched states), unit-tested without a network.

use crate::rig::protocol::RigState;
use crate::rig::MAX_CURRENT_MA;

/// The rig's safety limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Commands are clamped to ±this (mA).
    pub max_current_ma: f64,
    /// |θ̇| above this (rad/s) turns the motors off and ends the episode.
    pub max_speed: f64,
    /// A motor's command expires after this many control periods (then: zero current).
    pub watchdog_periods: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_current_ma: MAX_CURRENT_MA,
            // The rig controller's speed soft-limit (issue 11, the paper's rig).
            max_speed: 10.0,
            watchdog_periods: 2.0,
        }
    }
}

/// A command as the safety layer holds it: the clamped current and when it arrived.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Held {
    ma: f64,
    /// On the rig's clock, in control periods.
    at: f64,
}

/// The rig's safety layer: what current each motor may get, and the latched states. Pure (the
/// clock is passed in), so every rule is unit-tested without a network.
#[derive(Clone, Debug)]
pub struct Safety {
    limits: Limits,
    state: RigState,
    held: [Option<Held>; 2],
    /// While cooling: the clock (control periods) the cool-down ends at.
    cool_until: f64,
}

/// The protagonist motor's index in commands and currents.
pub const PROTAGONIST: usize = 0;
/// The adversary motor's index.
pub const ADVERSARY: usize = 1;

impl Safety {
    pub fn new(limits: Limits) -> Safety {
        Safety {
            limits,
            state: RigState::Running,
            held: [None, None],
            cool_until: 0.0,
        }
    }

    pub fn state(&self) -> RigState {
        self.state
    }

    /// Takes a command for `motor` at `clock` (control periods). A non-finite current is
    /// refused (and the motor's previous command left to expire); a finite one is clamped to
    /// the limit. Returns the current held and whether it was clamped.
    pub fn command(&mut self, motor: usize, ma: f64, clock: f64) -> Result<(f64, bool), String> {
        if !ma.is_finite() {
            return Err(format!(
                "command rejected: current {ma} is not a finite number"
            ));
        }
        let max = self.limits.max_current_ma;
        let held = ma.clamp(-max, max);
        self.held[motor] = Some(Held {
            ma: held,
            at: clock,
        });
        Ok((held, held != ma))
    }

    /// The currents the motors get at `clock`: zero under any latched state, zero for a motor
    /// whose command is older than the watchdog's periods, else the held command.
    pub fn currents(&self, clock: f64) -> [f64; 2] {
        if self.state != RigState::Running {
            return [0.0, 0.0];
        }
        self.held.map(|h| match h {
            Some(h) if clock - h.at < self.limits.watchdog_periods => h.ma,
            _ => 0.0,
        })
    }

    /// After a step: a speed over the limit latches `Overspeed`. True when it just latched.
    pub fn check_speed(&mut self, thetadot: f64) -> bool {
        if self.state == RigState::Running && thetadot.abs() > self.limits.max_speed {
            self.state = RigState::Overspeed;
            self.held = [None, None];
            return true;
        }
        false
    }

    /// The model ended the episode: motors off until a reset.
    pub fn terminate(&mut self) {
        if self.state == RigState::Running {
            self.state = RigState::Terminated;
            self.held = [None, None];
        }
    }

    /// Emergency stop: motors off, latched until [`Safety::clear_estop`].
    pub fn estop(&mut self) {
        self.state = RigState::EStop;
        self.held = [None, None];
    }

    /// The explicit reset of an emergency stop; the rod stays where it is (call reset next).
    pub fn clear_estop(&mut self) {
        if self.state == RigState::EStop {
            // The episode it interrupted is over: motors stay off until a reset.
            self.state = RigState::Terminated;
        }
    }

    /// A motor's thermal budget is spent: motors off, resets refused, until `clock` reaches
    /// `until` (control periods) and [`Safety::finish_cooling`] sees it.
    pub fn cool(&mut self, until: f64) {
        if self.state != RigState::EStop {
            self.state = RigState::Cooling;
            self.cool_until = until;
            self.held = [None, None];
        }
    }

    /// Control periods of cool-down left at `clock` (None when not cooling).
    pub fn cooling_left(&self, clock: f64) -> Option<f64> {
        (self.state == RigState::Cooling).then(|| (self.cool_until - clock).max(0.0))
    }

    /// Ends a cool-down whose time is up: the motors stay off until a reset (`Terminated`).
    /// True when it just ended (the caller refills the thermal budget).
    pub fn finish_cooling(&mut self, clock: f64) -> bool {
        if self.state == RigState::Cooling && clock >= self.cool_until {
            self.state = RigState::Terminated;
            return true;
        }
        false
    }

    /// A new episode: clears `Overspeed`/`Terminated` and forgets old commands. Refused under
    /// an emergency stop, which only `clear_estop` ends, and during a cool-down.
    pub fn reset(&mut self) -> Result<(), String> {
        if self.state == RigState::EStop {
            return Err(
                "the emergency stop is latched: clear it explicitly (clear_estop) first".into(),
            );
        }
        if self.state == RigState::Cooling {
            return Err("the motors are cooling down (thermal budget spent): reset again when the status leaves `cooling`".into());
        }
        self.state = RigState::Running;
        self.held = [None, None];
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            max_current_ma: 3000.0,
            max_speed: 10.0,
            watchdog_periods: 2.0,
        }
    }

    #[test]
    fn commands_are_clamped_and_non_finite_ones_refused() {
        let mut s = Safety::new(limits());
        assert_eq!(s.command(PROTAGONIST, 5000.0, 0.0), Ok((3000.0, true)));
        assert_eq!(s.command(ADVERSARY, -1e9, 0.0), Ok((-3000.0, true)));
        assert_eq!(s.currents(0.5), [3000.0, -3000.0]);
        assert_eq!(s.command(PROTAGONIST, 1200.0, 1.0), Ok((1200.0, false)));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert!(s.command(PROTAGONIST, bad, 1.0).is_err());
        }
        // The refused command changed nothing.
        assert_eq!(s.currents(1.0)[PROTAGONIST], 1200.0);
    }

    #[test]
    fn the_watchdog_zeroes_a_motor_after_two_periods() {
        let mut s = Safety::new(limits());
        assert_eq!(s.currents(0.0), [0.0, 0.0], "no command yet: no current");
        s.command(PROTAGONIST, 1000.0, 10.0).unwrap();
        s.command(ADVERSARY, 500.0, 11.0).unwrap();
        assert_eq!(s.currents(11.9), [1000.0, 500.0]);
        assert_eq!(s.currents(12.0), [0.0, 500.0]);
        assert_eq!(s.currents(13.0), [0.0, 0.0]);
    }

    #[test]
    fn overspeed_and_estop_latch_and_only_the_right_reset_clears_them() {
        let mut s = Safety::new(limits());
        s.command(PROTAGONIST, 1000.0, 0.0).unwrap();
        assert!(!s.check_speed(9.9));
        assert!(s.check_speed(-10.1));
        assert!(!s.check_speed(11.0), "latched once");
        assert_eq!(s.state(), RigState::Overspeed);
        s.command(PROTAGONIST, 1000.0, 0.0).unwrap();
        assert_eq!(s.currents(0.0), [0.0, 0.0]);
        s.reset().unwrap();
        assert_eq!(s.state(), RigState::Running);
        assert_eq!(s.currents(0.0), [0.0, 0.0], "old commands are forgotten");

        s.command(PROTAGONIST, 1000.0, 0.0).unwrap();
        s.estop();
        s.command(PROTAGONIST, 1000.0, 0.0).unwrap();
        assert_eq!(s.currents(0.0), [0.0, 0.0]);
        assert!(s.reset().unwrap_err().contains("clear_estop"));
        assert_eq!(s.state(), RigState::EStop);
        s.clear_estop();
        assert_ne!(
            s.state(),
            RigState::Running,
            "a cleared stop still needs a reset"
        );
        assert_eq!(s.currents(0.0), [0.0, 0.0]);
        s.reset().unwrap();
        s.command(PROTAGONIST, 1000.0, 0.0).unwrap();
        assert_eq!(s.currents(0.0), [1000.0, 0.0]);
    }

    #[test]
    fn a_cool_down_keeps_the_motors_off_and_refuses_resets_until_it_is_over() {
        let mut s = Safety::new(limits());
        s.command(PROTAGONIST, 1000.0, 0.0).unwrap();
        s.cool(30.0);
        assert_eq!(s.state(), RigState::Cooling);
        s.command(PROTAGONIST, 1000.0, 1.0).unwrap();
        assert_eq!(s.currents(1.0), [0.0, 0.0]);
        assert_eq!(s.cooling_left(10.0), Some(20.0));
        assert!(s.reset().unwrap_err().contains("cooling"));
        assert!(!s.finish_cooling(29.9));
        assert!(s.finish_cooling(30.0));
        assert!(!s.finish_cooling(31.0), "ends once");
        assert_eq!(s.state(), RigState::Terminated, "motors off until a reset");
        assert_eq!(s.cooling_left(31.0), None);
        s.reset().unwrap();
        s.command(PROTAGONIST, 1000.0, 31.0).unwrap();
        assert_eq!(s.currents(31.0), [1000.0, 0.0]);
        // An emergency stop wins over a cool-down.
        s.estop();
        s.cool(100.0);
        assert_eq!(s.state(), RigState::EStop);
    }
}
