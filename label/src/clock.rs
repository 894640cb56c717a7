//! The headset clock mapped to the host clock: `host_ns = headset_ns + offset + rate · (headset_ns − ref)`.
//!
//! Each completed `ClockPong` is one NTP exchange: T1 (headset, ping sent), T2 and T3 (host,
//! ping received and pong sent), T4 (headset, pong received). Its offset is
//! θ = ((T2 − T1) + (T3 − T4)) / 2 and its round-trip delay δ = (T4 − T1) − (T3 − T2).
//! Neither path's delay can be negative, so whatever the asymmetry of the two paths, the
//! true offset at the exchange's midpoint lies in [θ − δ/2, θ + δ/2]: each exchange is an
//! interval the true clock line must pass through, and nothing more is known. Real links are
//! asymmetric (a Wi-Fi uplink queues, a headset app reads replies late), so averaging θ over
//! many exchanges does not cancel the asymmetry; a bound does not need it to.
//!
//! The lines (offset, rate) through every interval form a convex polygon, found by
//! clipping. The estimate is the least-squares line through the θ weighted by 1/(δ/2)²
//! (exact when the paths are symmetric), moved into the polygon when it lies outside; the
//! furthest of the polygon's vertices from the estimate over the exchanges' span bounds its
//! error there (the stated uncertainty). The polygon is pinned by the quickest exchanges,
//! early and late; an exchange with a long delay constrains nothing. Exchanges that no single line passes through (a
//! host clock stepped, a misstamped reply) widen every interval by the least amount that
//! makes them consistent, and that slack is reported (and added to the bound).

use vrgps_protocol::ClockPong;

/// One exchange, reduced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockSample {
    /// Midpoint of T1 and T4, headset clock.
    pub headset_ns: i64,
    /// θ: host minus headset, nanoseconds (rounded down to whole ones).
    pub offset_ns: i64,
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
        // Differences in integers first: host times near 1.8e18 ns have no room in an f64's
        // 53 bits for nanoseconds.
        let (t1, t2, t3, t4) = (p.t1_headset_ns, p.t2_host_ns, p.t3_host_ns, p.t4_headset_ns);
        let delay_ns = ((t4 - t1) - (t3 - t2)) as f64;
        if delay_ns < 0.0 {
            return None;
        }
        let twice = i128::from(t2 - t1) + i128::from(t3 - t4);
        Some(ClockSample {
            headset_ns: t1 + (t4 - t1) / 2,
            offset_ns: i64::try_from(twice.div_euclid(2)).ok()?,
            delay_ns,
        })
    }
}

/// Settings of the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockConfig {
    /// The largest rate error a clock line may have (dimensionless; 1e-3 = 1000 ppm, far
    /// beyond any crystal).
    pub max_rate: f64,
    /// Added to every exchange's half-delay: the clocks' own granularity, nanoseconds.
    pub tolerance_ns: f64,
}

impl Default for ClockConfig {
    fn default() -> Self {
        ClockConfig { max_rate: 1e-3, tolerance_ns: 1_000.0 }
    }
}

/// A fitted clock model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockFit {
    /// Headset time the fit is centred on.
    pub reference_headset_ns: i64,
    /// Host minus headset at the reference, nanoseconds.
    pub offset_ns: i64,
    /// Rate error: d(host − headset)/d(headset), dimensionless (80 ppm = 8e-5).
    pub rate: f64,
    /// Exchanges used (every usable one) and received.
    pub used: usize,
    /// See `used`.
    pub received: usize,
    /// The most the fitted line can be off anywhere in the exchanges' span, given only
    /// that no path's delay is negative, nanoseconds (with inconsistent exchanges, plus the
    /// slack that made them consistent).
    pub bound_ns: f64,
    /// Half the range of rates consistent with the exchanges (dimensionless).
    pub rate_bound: f64,
    /// How much every interval had to be widened for one line to pass through all of them
    /// (0 for consistent exchanges), nanoseconds.
    pub slack_ns: f64,
    /// The smallest round-trip delay seen, nanoseconds.
    pub min_delay_ns: f64,
    /// Headset-time span of the used exchanges.
    pub first_headset_ns: i64,
    /// See `first_headset_ns`.
    pub last_headset_ns: i64,
}

impl ClockFit {
    /// The host time of a headset time.
    pub fn to_host_ns(&self, headset_ns: i64) -> i64 {
        let dt = (headset_ns - self.reference_headset_ns) as f64;
        headset_ns + self.offset_ns + (self.rate * dt).round() as i64
    }

    /// The stated uncertainty of the fit within its span, nanoseconds: [`ClockFit::bound_ns`],
    /// a bound, not a standard error (a path asymmetry is a bias, which no number of
    /// exchanges averages away).
    pub fn uncertainty_ns(&self) -> f64 {
        self.bound_ns
    }
}

/// A jump of θ between consecutive exchanges beyond their delays and this much is a new
/// headset clock (100 ms: a crystal's drift between exchanges is microseconds).
pub const CLOCK_RESTART_NS: f64 = 100_000_000.0;

/// Collects exchanges and fits them.
#[derive(Debug, Clone, Default)]
pub struct ClockModel {
    config: ClockConfig,
    samples: Vec<ClockSample>,
    /// Exchanges pushed, usable or not.
    received: usize,
}

/// A point of the (offset, rate) plane: offset in ns about the exchanges' mean θ, rate in
/// ns per second of headset time.
type Line = [f64; 2];

/// The part of convex `polygon` where `ca·a + cb·b ≤ c` (Sutherland–Hodgman, one edge).
fn clip(polygon: &[Line], ca: f64, cb: f64, c: f64) -> Vec<Line> {
    let inside = |p: &Line| ca * p[0] + cb * p[1] <= c;
    let mut out = Vec::with_capacity(polygon.len() + 1);
    for (i, p) in polygon.iter().enumerate() {
        let q = &polygon[(i + 1) % polygon.len()];
        let (pin, qin) = (inside(p), inside(q));
        if pin {
            out.push(*p);
        }
        if pin != qin {
            let fp = ca * p[0] + cb * p[1] - c;
            let fq = ca * q[0] + cb * q[1] - c;
            let s = fp / (fp - fq);
            out.push([p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1])]);
        }
    }
    out
}

/// The lines through every interval `(x_s, lo, hi)`, widened by `slack` each way, inside
/// `start`; empty when there are none.
fn feasible(start: &[Line], intervals: &[(f64, f64, f64)], slack: f64) -> Vec<Line> {
    let mut polygon = start.to_vec();
    for &(x, lo, hi) in intervals {
        // a + b·x ≤ hi + slack and −a − b·x ≤ −(lo − slack).
        polygon = clip(&polygon, 1.0, x, hi + slack);
        if polygon.is_empty() {
            break;
        }
        polygon = clip(&polygon, -1.0, -x, -(lo - slack));
        if polygon.is_empty() {
            break;
        }
    }
    polygon
}

/// The estimate: the least-squares line through the exchanges' θ, each weighted by the
/// inverse square of its half-delay (a quick exchange is a tight one), moved to the nearest
/// line of the feasible `polygon` when it lies outside it. With symmetric paths that is the
/// exact line; with asymmetric ones, the quick exchanges dominate and the polygon keeps it
/// honest. `half_span_s` scales rates to offsets for "nearest".
fn estimate(polygon: &[Line], intervals: &[(f64, f64, f64)], half_span_s: f64) -> Line {
    let (mut sw, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(x, lo, hi) in intervals {
        let half = ((hi - lo) / 2.0).max(1.0);
        let w = 1.0 / (half * half);
        let y = (hi + lo) / 2.0;
        sw += w;
        sx += w * x;
        sy += w * y;
        sxx += w * x * x;
        sxy += w * x * y;
    }
    let det = sw * sxx - sx * sx;
    let line = if det > 1e-12 * sw * sxx.max(1e-300) {
        let b = (sw * sxy - sx * sy) / det;
        [(sy - b * sx) / sw, b]
    } else {
        [sy / sw, 0.0]
    };
    nearest_in(polygon, line, half_span_s.max(1e-3))
}

/// The point of convex `polygon` nearest `p`, with rates scaled by `scale` seconds.
fn nearest_in(polygon: &[Line], p: Line, scale: f64) -> Line {
    let n = polygon.len();
    if n == 0 {
        return p;
    }
    let to = |q: &Line| [q[0], q[1] * scale];
    let from = |q: [f64; 2]| [q[0], q[1] / scale];
    let sp = to(&p);
    // Inside when on the same side of every edge (either orientation).
    let side = |i: usize| {
        let (a, b) = (to(&polygon[i]), to(&polygon[(i + 1) % n]));
        (b[0] - a[0]) * (sp[1] - a[1]) - (b[1] - a[1]) * (sp[0] - a[0])
    };
    if n >= 3 {
        let sides: Vec<f64> = (0..n).map(side).collect();
        if sides.iter().all(|s| *s >= 0.0) || sides.iter().all(|s| *s <= 0.0) {
            return p;
        }
    }
    let mut best = (f64::INFINITY, to(&polygon[0]));
    for i in 0..n {
        let (a, b) = (to(&polygon[i]), to(&polygon[(i + 1) % n]));
        let d = [b[0] - a[0], b[1] - a[1]];
        let len2 = d[0] * d[0] + d[1] * d[1];
        let t = if len2 > 0.0 {
            (((sp[0] - a[0]) * d[0] + (sp[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = [a[0] + t * d[0], a[1] + t * d[1]];
        let dist = (q[0] - sp[0]).powi(2) + (q[1] - sp[1]).powi(2);
        if dist < best.0 {
            best = (dist, q);
        }
    }
    from(best.1)
}

impl ClockModel {
    /// An empty model.
    pub fn new(config: ClockConfig) -> ClockModel {
        ClockModel { config, samples: Vec::new(), received: 0 }
    }

    /// Adds a completed exchange; returns whether it was usable.
    pub fn push(&mut self, pong: &ClockPong) -> bool {
        self.received += 1;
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

    /// The exchanges of the headset's current clock: after the last place where θ jumps by
    /// more than [`CLOCK_RESTART_NS`] beyond what the two exchanges' delays allow (an app
    /// restarted, its clock from zero again), in arrival order.
    fn current_epoch(&self) -> &[ClockSample] {
        let start = self
            .samples
            .windows(2)
            .rposition(|w| {
                let allowed = (w[0].delay_ns + w[1].delay_ns) / 2.0 + CLOCK_RESTART_NS;
                ((w[1].offset_ns - w[0].offset_ns) as f64).abs() > allowed
            })
            .map_or(0, |i| i + 1);
        &self.samples[start..]
    }

    /// The fit through the exchanges of the headset's current clock, `None` before the
    /// first.
    pub fn fit(&self) -> Option<ClockFit> {
        let samples = self.current_epoch();
        let n = samples.len();
        if n == 0 {
            return None;
        }
        let first = samples.iter().map(|s| s.headset_ns).min()?;
        let last = samples.iter().map(|s| s.headset_ns).max()?;
        let reference = first + (last - first) / 2;
        let base = samples[0].offset_ns;
        let tolerance = self.config.tolerance_ns.max(0.0);
        // Seconds of headset time about the reference; offsets about the mean θ.
        let intervals: Vec<(f64, f64, f64)> = samples
            .iter()
            .map(|s| {
                let x = (s.headset_ns - reference) as f64 * 1e-9;
                let half = s.delay_ns / 2.0 + tolerance;
                let theta = (s.offset_ns - base) as f64;
                (x, theta - half, theta + half)
            })
            .collect();
        let lo = intervals.iter().map(|i| i.1).fold(f64::INFINITY, f64::min);
        let hi = intervals.iter().map(|i| i.2).fold(f64::NEG_INFINITY, f64::max);
        let max_b = self.config.max_rate.abs().max(1e-9) * 1e9;
        let margin = hi - lo + 1e6;
        let start = [
            [lo - margin, -max_b],
            [hi + margin, -max_b],
            [hi + margin, max_b],
            [lo - margin, max_b],
        ];
        let mut slack = 0.0;
        let mut polygon = feasible(&start, &intervals, 0.0);
        if polygon.is_empty() {
            // The least widening that lets one line through every interval (bisection; a
            // flat line through the middle of all of them always passes at `hi − lo`).
            let (mut ok, mut bad) = (hi - lo, 0.0);
            for _ in 0..48 {
                let mid = (ok + bad) / 2.0;
                if feasible(&start, &intervals, mid).is_empty() {
                    bad = mid;
                } else {
                    ok = mid;
                }
            }
            slack = ok;
            polygon = feasible(&start, &intervals, ok);
        }
        let [a, b] = estimate(&polygon, &intervals, (last - first) as f64 * 0.5e-9);
        let (x0, x1) = ((first - reference) as f64 * 1e-9, (last - reference) as f64 * 1e-9);
        let bound_ns = polygon
            .iter()
            .flat_map(|v| [x0, x1].map(|x| ((v[0] - a) + (v[1] - b) * x).abs()))
            .fold(0.0, f64::max)
            + slack;
        let b_min = polygon.iter().map(|v| v[1]).fold(f64::INFINITY, f64::min);
        let b_max = polygon.iter().map(|v| v[1]).fold(f64::NEG_INFINITY, f64::max);
        Some(ClockFit {
            reference_headset_ns: reference,
            offset_ns: base + a.round() as i64,
            rate: b * 1e-9,
            used: n,
            received: self.received.max(n),
            bound_ns,
            rate_bound: (b_max - b_min) / 2.0 * 1e-9,
            slack_ns: slack,
            min_delay_ns: samples.iter().map(|s| s.delay_ns).fold(f64::INFINITY, f64::min),
            first_headset_ns: first,
            last_headset_ns: last,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A true headset clock `headset = offset + host·(1 + drift)` and one exchange sent at
    /// `host_ns` with the given one-way delays.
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

    /// The true host time of a headset time, for [`exchange`]'s clock.
    fn true_host(headset: i64, offset_ns: i64, ppm: f64) -> f64 {
        (headset - offset_ns) as f64 / (1.0 + ppm * 1e-6)
    }

    /// A small deterministic generator (xorshift), uniform in [0, 1).
    struct Uniform(u64);
    impl Uniform {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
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
        for host in [0i64, 17_000_000_000, 58_000_000_000] {
            let headset = 12_500_000_000 + host + (host as f64 * 80e-6) as i64;
            let err = fit.to_host_ns(headset) - host;
            assert!(err.abs() < 20_000, "{err} ns at {host}");
        }
        assert!((fit.rate + 80e-6).abs() < 1e-6, "{}", fit.rate);
        // Every exchange is ±3 ms wide: that is all the fit can promise.
        assert!((fit.bound_ns - 3_001_000.0).abs() < 20_000.0, "{}", fit.bound_ns);
        assert_eq!(fit.slack_ns, 0.0);
    }

    /// A link whose delay is all on one side (the headset reads replies late, a Wi-Fi
    /// uplink queues): averaging θ keeps the whole bias; the bound still holds, and the
    /// quickest exchanges pin the line.
    #[test]
    fn one_sided_and_asymmetric_delays_stay_within_the_stated_bound() {
        for seed in 1..=40u64 {
            let mut rng = Uniform(0x9e37_79b9_7f4a_7c15 ^ seed.wrapping_mul(0xbf58_476d_1ce4_e5b9));
            let (offset, ppm) = (12_500_000_000i64 + seed as i64 * 1_000_003, 80.0 - seed as f64);
            let mut model = ClockModel::new(ClockConfig::default());
            for k in 0..160 {
                // Up 0.1–0.4 ms; down 0.1 ms to 12 ms, skewed long; every tenth exchange
                // has a 30 ms uplink stall instead.
                let up = if k % 10 == 3 { 30_000_000 } else { 100_000 + (rng.next() * 3e5) as i64 };
                let down = 100_000 + (rng.next().powi(3) * 12e6) as i64;
                model.push(&exchange(k, i64::from(k) * 500_000_000, up, down, offset, ppm));
            }
            let fit = model.fit().expect("fit");
            let worst = (0..=80)
                .map(|i| {
                    let host = i as f64 * 1e9;
                    let headset = offset + host as i64 + (host * ppm * 1e-6) as i64;
                    (fit.to_host_ns(headset) as f64 - true_host(headset, offset, ppm)).abs()
                })
                .fold(0.0, f64::max);
            assert!(worst <= fit.bound_ns, "seed {seed}: error {worst} ns, bound {}", fit.bound_ns);
            assert!(fit.bound_ns < 400_000.0, "seed {seed}: bound {} ns", fit.bound_ns);
            assert!((fit.rate + ppm * 1e-6).abs() < 5e-6, "seed {seed}: {}", fit.rate * 1e6);
        }
    }

    #[test]
    fn exchanges_no_line_passes_through_are_widened_and_said_so() {
        let mut model = ClockModel::new(ClockConfig::default());
        // The host clock steps by 2 ms halfway through: no single line fits.
        for k in 0..20 {
            let step = if k >= 10 { 2_000_000 } else { 0 };
            let mut pong = exchange(k, i64::from(k) * 1_000_000_000, 200_000, 200_000, 0, 0.0);
            pong.t2_host_ns += step;
            pong.t3_host_ns += step;
            model.push(&pong);
        }
        let fit = model.fit().expect("fit");
        assert!(fit.slack_ns > 0.0, "{fit:?}");
        assert!(fit.bound_ns > fit.slack_ns);
    }

    /// Exchanges of a headset app that was restarted (its clock from zero again) before
    /// the take: only the current clock's are fitted.
    #[test]
    fn a_restarted_headset_clock_is_fitted_on_its_own_exchanges() {
        let mut model = ClockModel::new(ClockConfig::default());
        for k in 0..30 {
            model.push(&exchange(
                k,
                i64::from(k) * 500_000_000,
                300_000,
                300_000,
                9_000_000_000,
                0.0,
            ));
        }
        for k in 0..30 {
            let host = 20_000_000_000 + i64::from(k) * 500_000_000;
            model.push(&exchange(100 + k, host, 300_000, 300_000, -20_000_000_000, 0.0));
        }
        let fit = model.fit().expect("fit");
        assert_eq!((fit.used, fit.received), (30, 60));
        assert_eq!(fit.slack_ns, 0.0);
        let headset = -20_000_000_000 + 25_000_000_000;
        let err = fit.to_host_ns(headset) as f64 - true_host(headset, -20_000_000_000, 0.0);
        assert!(err.abs() < 1_000.0, "{err}");
    }

    #[test]
    fn one_exchange_is_an_offset_within_half_its_delay() {
        let mut model = ClockModel::new(ClockConfig::default());
        model.push(&exchange(1, 5_000_000_000, 1_000_000, 3_000_000, 7_000_000, 0.0));
        let fit = model.fit().expect("fit");
        assert!((fit.bound_ns - 2_001_000.0).abs() < 1_000.0, "{}", fit.bound_ns);
        let headset = 7_000_000 + 5_000_000_000;
        let err = fit.to_host_ns(headset) as f64 - true_host(headset, 7_000_000, 0.0);
        assert!(err.abs() <= fit.bound_ns, "{err}");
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
        model.push(&exchange(2, 0, 1_000, 1_000, 0, 0.0));
        assert_eq!(model.fit().map(|f| (f.used, f.received)), Some((1, 3)));
    }
}
