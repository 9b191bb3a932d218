//! The drilling channels a driller logs besides the bit speed — rate of penetration,
//! torque on bit, weight on bit — reduced to what the learned-summary likelihood reads
//! of them: their mean and standard deviation over the window (docs/method.md §6.7).
//!
//! Why these two numbers: the bit–rock law is −L_bᵀ G_b L_b ẋ, so the mean torque and
//! the mean rate of penetration move with the diagonal entries G₁₁ and G₂₂ that the
//! spectrum of ω_bit hardly sees (its shape speaks of G₁₂), and their spread with the
//! coupling. Two numbers per channel cost 16 bytes a realization; a channel's spectrum
//! would cost 8·n_freq and is not needed by a regression of three numbers.

use serde::{Deserialize, Serialize};

use crate::model::realization::Record;

/// A channel of the record besides ω_bit.
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Channel {
    /// Rate of penetration, m/s (the bit's axial speed while on bottom, else 0).
    Rop,
    /// Torque on bit, N m.
    Tob,
    /// Weight on bit, N.
    Wob,
}

impl Channel {
    /// Every channel, in the order of [`Channels`].
    pub const ALL: [Channel; 3] = [Channel::Rop, Channel::Tob, Channel::Wob];

    /// The channel's name, as a job spec and a result write it (its serde name).
    pub fn name(self) -> &'static str {
        match self {
            Channel::Rop => "rop",
            Channel::Tob => "tob",
            Channel::Wob => "wob",
        }
    }
}

/// Mean and standard deviation (1/n) of a channel over the window's samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Moments {
    /// The mean, in the channel's unit.
    pub mean: f64,
    /// The standard deviation (1/n), in the channel's unit.
    pub sd: f64,
}

impl Moments {
    /// The moments of `values` (0, 0 for an empty slice), in one fixed summation order.
    pub fn of(values: &[f64]) -> Moments {
        if values.is_empty() {
            return Moments::default();
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
        Moments {
            mean,
            sd: var.sqrt(),
        }
    }
}

/// The moments of every channel of one realization's window.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Channels {
    /// Rate of penetration, m/s.
    pub rop: Moments,
    /// Torque on bit, N m.
    pub tob: Moments,
    /// Weight on bit, N.
    pub wob: Moments,
}

impl Channels {
    /// The number of stored values (and of blob f64s): mean and sd of each channel.
    pub const LEN: usize = 6;

    /// The moments of the record's `rop`, `tob` and `wob` samples.
    pub fn of(record: &Record) -> Channels {
        Channels {
            rop: Moments::of(&record.rop),
            tob: Moments::of(&record.tob),
            wob: Moments::of(&record.wob),
        }
    }

    /// The moments of one channel.
    pub fn get(&self, channel: Channel) -> Moments {
        match channel {
            Channel::Rop => self.rop,
            Channel::Tob => self.tob,
            Channel::Wob => self.wob,
        }
    }

    /// The features of `selected` (mean, then sd, channel by channel), appended to `out`.
    pub fn features_into(&self, selected: &[Channel], out: &mut Vec<f64>) {
        for &c in selected {
            let m = self.get(c);
            out.extend([m.mean, m.sd]);
        }
    }

    /// The stored form: rop mean, rop sd, tob mean, tob sd, wob mean, wob sd.
    pub fn to_values(self) -> [f64; Channels::LEN] {
        [
            self.rop.mean,
            self.rop.sd,
            self.tob.mean,
            self.tob.sd,
            self.wob.mean,
            self.wob.sd,
        ]
    }

    /// The inverse of [`Channels::to_values`]; None unless `v` has exactly
    /// [`Channels::LEN`] values.
    pub fn from_values(v: &[f64]) -> Option<Channels> {
        let &[rm, rs, tm, ts, wm, ws] = v else {
            return None;
        };
        let m = |mean, sd| Moments { mean, sd };
        Some(Channels {
            rop: m(rm, rs),
            tob: m(tm, ts),
            wob: m(wm, ws),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_are_those_of_a_known_sample() {
        // 1, 2, 3, 4: mean 2.5, population variance 1.25.
        let m = Moments::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m.mean, 2.5);
        assert!((m.sd - 1.25_f64.sqrt()).abs() < 1e-15);
        assert_eq!(Moments::of(&[]), Moments::default());
        // A constant has no spread.
        assert_eq!(Moments::of(&[7.0; 5]).sd, 0.0);
    }

    #[test]
    fn the_stored_form_round_trips_and_features_follow_the_selection() {
        let c = Channels {
            rop: Moments { mean: 1.0, sd: 2.0 },
            tob: Moments { mean: 3.0, sd: 4.0 },
            wob: Moments { mean: 5.0, sd: 6.0 },
        };
        assert_eq!(c.to_values(), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(Channels::from_values(&c.to_values()), Some(c));
        assert_eq!(Channels::from_values(&[1.0; 5]), None);
        let mut f = Vec::new();
        c.features_into(&[Channel::Tob, Channel::Wob], &mut f);
        assert_eq!(f, [3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn channels_of_a_record_read_its_window() {
        let r = Record {
            rop: vec![0.0, 0.002],
            tob: vec![1000.0, 3000.0],
            wob: vec![1e5, 1e5],
            ..Record::default()
        };
        let c = Channels::of(&r);
        assert_eq!(c.rop.mean, 0.001);
        assert_eq!(
            c.tob,
            Moments {
                mean: 2000.0,
                sd: 1000.0
            }
        );
        assert_eq!(c.wob.sd, 0.0);
    }
}
