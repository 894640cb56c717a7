//! The headset clock mapped to the host clock: `host_ns = headset_ns + offset + rate · (headset_ns − ref)`.
//!
//! Each completed `ClockPong` is one NTP exchange: T1 (headset, ping sent), T2 and T3 (host,
//! ping received and pong sent), T4 (headset, pong received). Its offset is
//! θ = ((T2 − T1) + (T3 − T4)) / 2 and its round-trip delay δ = (T4 − T1) − (T3 − T2); an
//! unknown asymmetry of the two paths makes θ wrong by up to ±δ/2, so low-delay exchanges are
//! the trustworthy ones. The fit keeps, in every `bin_ns` of headset time, the half of the
//! exchanges with the smallest delays (NTP's clock filter keeps only the least; averaging
//! several cancels more of the asymmetry), then fits offset and rate through them by least
//! squares; with too few, too close or too noisy exchanges (the rate's standard error above
//! `max_rate_error`) the rate is left at zero. Refit whenever new exchanges arrive.

use vrgps_protocol::ClockPong;

/// One exchange, reduced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockSample {
    /// Midpoint of T1 and T4, headset clock.
    pub headset_ns: i64,
    /// θ: host minus headset, nanoseconds.
    pub offset_ns: f64,
    /// δ: round-trip network delay, nanoseconds.
    pub delay_ns: f64,
}

impl ClockSample {
    /// The exchange's sample, or `None` when it is not completed or its times are
    /// impossible (negative delay, T4 before T1).
    pub fn from_pong(p: &ClockPong) -> Option<ClockSample> {
        if p.t4_headset_ns == 0 || p.t4_headset_ns < p.t1_headset_ns || p.t3_host_ns < p.t2_host_ns
        {
            return None;
        }
        let (t1, t2, t3, t4) = (
            p.t1_headset_ns as f64,
            p.t2_host_ns as f64,
            p.t3_host_ns as f64,
            p.t4_headset_ns as f64,
        );
        let delay_ns = (t4 - t1) - (t3 - t2);
        if delay_ns < 0.0 {
            return None;
        }
        Some(ClockSample {
            headset_ns: p.t1_headset_ns + (p.t4_headset_ns - p.t1_headset_ns) / 2,
            offset_ns: ((t2 - t1) + (t3 - t4)) / 2.0,
            delay_ns,
        })
    }
}

/// Settings of the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockConfig {
    /// Keep the lower-delay half of the exchanges in each bin of this much headset time.
    pub bin_ns: i64,
    /// Fit a rate only over at least this span of kept exchanges.
    pub min_rate_span_ns: i64,
    /// ... and only when its standard error is at most this (dimensionless; 2e-5 = 20 ppm).
    pub max_rate_error: f64,
}

impl Default for ClockConfig {
    fn default() -> Self {
        ClockConfig { bin_ns: 4_000_000_000, min_rate_span_ns: 4_000_000_000, max_rate_error: 2e-5 }
    }
}

/// A fitted clock model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockFit {
    /// Headset time the fit is centred on.
    pub reference_headset_ns: i64,
    /// Host minus headset at the reference, nanoseconds.
    pub offset_ns: f64,
    /// Rate error: d(host − headset)/d(headset), dimensionless (80 ppm = 8e-5).
    pub rate: f64,
    /// Exchanges used (the lower-delay half of each bin) and received.
    pub used: usize,
    /// See `used`.
    pub received: usize,
    /// RMS residual of the used exchanges about the fit, nanoseconds.
    pub residual_rms_ns: f64,
    /// Median half-delay of the used exchanges: the bound on the error an unknown path
    /// asymmetry can cause, nanoseconds.
    pub half_delay_ns: f64,
    /// Headset-time span of the used exchanges.
    pub first_headset_ns: i64,
    /// See `first_headset_ns`.
    pub last_headset_ns: i64,
}

impl ClockFit {
    /// The host time of a headset time.
    pub fn to_host_ns(&self, headset_ns: i64) -> i64 {
        let dt = (headset_ns - self.reference_headset_ns) as f64;
        headset_ns + (self.offset_ns + self.rate * dt).round() as i64
    }

    /// The standard error (1σ) of the fitted offset, nanoseconds: the exchanges' scatter
    /// about the fit over √(used). With too few exchanges to show a scatter, each is taken
    /// to be off by an unknown path asymmetry spread evenly over ±δ/2 (σ = δ/2/√3).
    pub fn uncertainty_ns(&self) -> f64 {
        let per_exchange = self.residual_rms_ns.max(self.half_delay_ns / 3f64.sqrt());
        per_exchange / (self.used.max(1) as f64).sqrt()
    }
}

/// Collects exchanges and fits them.
#[derive(Debug, Clone, Default)]
pub struct ClockModel {
    config: ClockConfig,
    samples: Vec<ClockSample>,
}

impl ClockModel {
    /// An empty model.
    pub fn new(config: ClockConfig) -> ClockModel {
        ClockModel { config, samples: Vec::new() }
    }

    /// Adds a completed exchange; returns whether it was usable.
    pub fn push(&mut self, pong: &ClockPong) -> bool {
        match ClockSample::from_pong(pong) {
            Some(s) => {
                self.samples.push(s);
                true
            }
            None => false,
        }
    }

    /// Exchanges so far.
    pub fn samples(&self) -> &[ClockSample] {
        &self.samples
    }

    /// The fit through the exchanges so far, `None` before the first.
    pub fn fit(&self) -> Option<ClockFit> {
        if self.samples.is_empty() {
            return None;
        }
        let mut sorted = self.samples.clone();
        sorted.sort_by_key(|s| s.headset_ns);
        // The lower-delay half of each bin's exchanges (at least one): a delayed exchange
        // (queueing, a retransmission) is the likeliest to be asymmetric, while averaging
        // the quick ones cancels the rest of the asymmetry.
        let bin = self.config.bin_ns.max(1);
        let mut kept: Vec<ClockSample> = Vec::new();
        for group in
            sorted.chunk_by(|a, b| a.headset_ns.div_euclid(bin) == b.headset_ns.div_euclid(bin))
        {
            let mut group = group.to_vec();
            group.sort_by(|a, b| a.delay_ns.total_cmp(&b.delay_ns));
            group.truncate(group.len().div_ceil(2));
            group.sort_by_key(|s| s.headset_ns);
            kept.extend(group);
        }
        let n = kept.len();
        let first = kept[0].headset_ns;
        let last = kept[n - 1].headset_ns;
        let reference = first + (last - first) / 2;
        let xs: Vec<f64> = kept.iter().map(|s| (s.headset_ns - reference) as f64).collect();
        let ys: Vec<f64> = kept.iter().map(|s| s.offset_ns).collect();
        let mean_x = xs.iter().sum::<f64>() / n as f64;
        let mean_y = ys.iter().sum::<f64>() / n as f64;
        let sxx: f64 = xs.iter().map(|x| (x - mean_x).powi(2)).sum();
        let slope = if sxx > 0.0 {
            xs.iter().zip(&ys).map(|(x, y)| (x - mean_x) * (y - mean_y)).sum::<f64>() / sxx
        } else {
            0.0
        };
        // The rate is fitted only when the exchanges pin it down: enough of them, over
        // enough time, with a standard error below `max_rate_error`. Otherwise a noisy
        // slope would do more harm at the ends than the drift it corrects.
        let slope_error = if n >= 3 && sxx > 0.0 {
            let ss: f64 =
                xs.iter().zip(&ys).map(|(x, y)| (y - mean_y - slope * (x - mean_x)).powi(2)).sum();
            (ss / (n - 2) as f64 / sxx).sqrt()
        } else {
            f64::INFINITY
        };
        let rate = if last - first >= self.config.min_rate_span_ns
            && slope_error <= self.config.max_rate_error
        {
            slope
        } else {
            0.0
        };
        let offset_ns = mean_y - rate * mean_x;
        let residual_rms_ns = if n > 1 {
            let ss: f64 = xs.iter().zip(&ys).map(|(x, y)| (y - offset_ns - rate * x).powi(2)).sum();
            let dof = if rate == 0.0 { n - 1 } else { n.saturating_sub(2).max(1) };
            (ss / dof as f64).sqrt()
        } else {
            0.0
        };
        let mut halves: Vec<f64> = kept.iter().map(|s| s.delay_ns / 2.0).collect();
        halves.sort_by(f64::total_cmp);
        Some(ClockFit {
            reference_headset_ns: reference,
            offset_ns,
            rate,
            used: n,
            received: self.samples.len(),
            residual_rms_ns,
            half_delay_ns: halves[n / 2],
            first_headset_ns: first,
            last_headset_ns: last,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Host = headset·(1 − drift) − offset... built the other way round: a true headset clock
    /// `headset = offset + host·(1 + drift)`, exchanges with given one-way delays.
    fn exchange(
        seq: u32,
        host_ns: i64,
        up_ns: i64,
        down_ns: i64,
        offset_ns: i64,
        ppm: f64,
    ) -> ClockPong {
        let headset = |host: i64| offset_ns + host + (host as f64 * ppm * 1e-6) as i64;
        let t2 = host_ns + up_ns;
        let t3 = t2 + 100_000;
        ClockPong {
            seq,
            t1_headset_ns: headset(host_ns),
            t2_host_ns: t2,
            t3_host_ns: t3,
            t4_headset_ns: headset(t3 + down_ns),
        }
    }

    #[test]
    fn symmetric_delays_give_the_exact_offset_and_rate() {
        let mut model = ClockModel::new(ClockConfig::default());
        for k in 0..30 {
            assert!(model.push(&exchange(
                k,
                i64::from(k) * 2_000_000_000,
                3_000_000,
                3_000_000,
                12_500_000_000,
                80.0
            )));
        }
        let fit = model.fit().expect("fit");
        // headset = off + host(1+d) → host = (headset − off)/(1+d).
        for host in [0i64, 17_000_000_000, 58_000_000_000] {
            let headset = 12_500_000_000 + host + (host as f64 * 80e-6) as i64;
            let err = fit.to_host_ns(headset) - host;
            assert!(err.abs() < 20_000, "{err} ns at {host}");
        }
        assert!((fit.rate + 80e-6).abs() < 1e-6, "{}", fit.rate);
        assert!((fit.half_delay_ns - 3_000_000.0).abs() < 1_000.0, "{}", fit.half_delay_ns);
    }

    #[test]
    fn the_delayed_exchanges_of_a_bin_are_left_out() {
        let mut model =
            ClockModel::new(ClockConfig { bin_ns: 10_000_000_000, ..Default::default() });
        // Same bin: two quiet exchanges, two with a slow uplink (biased by +δ/2).
        for (k, up) in [(1, 1_000_000), (2, 40_000_000), (3, 1_000_000), (4, 30_000_000)] {
            model.push(&exchange(
                k,
                i64::from(k) * 1_000_000_000,
                up,
                1_000_000,
                5_000_000_000,
                0.0,
            ));
        }
        let fit = model.fit().expect("fit");
        assert_eq!((fit.used, fit.received), (2, 4));
        assert!((fit.offset_ns + 5_000_000_000.0).abs() < 1.0, "{}", fit.offset_ns);
        assert_eq!(fit.rate, 0.0);
    }

    #[test]
    fn a_noisy_rate_is_not_fitted() {
        let mut model = ClockModel::new(ClockConfig::default());
        // Three exchanges 4 s apart with 1 ms and 9 ms uplinks: offsets off by up to 4 ms.
        for (k, up) in [(0, 1_000_000), (1, 9_000_000), (2, 1_000_000)] {
            model.push(&exchange(k, i64::from(k) * 4_000_000_000, up, 1_000_000, 0, 0.0));
        }
        let fit = model.fit().expect("fit");
        assert_eq!(fit.rate, 0.0, "a slope from 3 noisy points is worse than none");
    }

    #[test]
    fn incomplete_and_impossible_exchanges_are_refused() {
        let mut model = ClockModel::new(ClockConfig::default());
        let mut p = exchange(1, 0, 1, 1, 0, 0.0);
        p.t4_headset_ns = 0;
        assert!(!model.push(&p));
        let mut p = exchange(1, 0, 1, 1, 0, 0.0);
        p.t4_headset_ns = p.t1_headset_ns - 1;
        assert!(!model.push(&p));
        assert!(model.fit().is_none());
    }

    #[test]
    fn a_short_span_fits_the_offset_only() {
        let mut model =
            ClockModel::new(ClockConfig { bin_ns: 1_000_000_000, ..Default::default() });
        for k in 0..3 {
            model.push(&exchange(k, i64::from(k) * 1_500_000_000, 2_000_000, 2_000_000, 0, 500.0));
        }
        let fit = model.fit().expect("fit");
        assert_eq!(fit.rate, 0.0, "3 s is too short for a rate");
        assert!(fit.residual_rms_ns > 0.0);
    }
}
