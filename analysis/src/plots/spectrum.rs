//! The amplitude spectra at the attitude rate, where a law's chattering shows.

use anyhow::Result;

use super::data::{PlotData, Tail};
use super::draw::{COLORS, Line, Panel, Stroke, stacked};
use super::{Root, RunSetup};

/// A series a spectrum can be drawn of: enough samples, not constant (the reduced plants have no
/// rotors).
pub(super) fn has_spectrum(tail: &Tail) -> bool {
    let v = &tail.0;
    v.len() >= 256 && v.iter().any(|x| *x != v[0])
}

/// Attitude-loop samples whose spacing gives the spectra's rate.
pub(super) const RATE_SAMPLES: usize = 65;

/// The rate the spectra's samples came at: the attitude loop's, as measured (the median spacing
/// of its first samples), else as set. Two samples alone do not do: a realtime loop that catches
/// up runs twice on one state, 0 ns apart, which read as 1 GHz and drew five million harmonics.
pub(super) fn spectrum_rate(d: &PlotData, setup: &RunSetup) -> f64 {
    let mut gaps: Vec<u64> =
        d.attitude_times.windows(2).map(|w| w[1].saturating_sub(w[0])).filter(|g| *g > 0).collect();
    gaps.sort_unstable();
    match gaps.get(gaps.len() / 2) {
        Some(g) if gaps.len() >= 8 || setup.attitude_hz.is_none() => 1e9 / *g as f64,
        _ => setup.attitude_hz.unwrap_or(1000.0),
    }
}

/// Frequencies (Hz) of the position loop's rate and its harmonics up to Nyquist.
pub(super) fn loop_harmonics(setup: &RunSetup, rate: f64) -> Vec<f64> {
    match setup.position_hz {
        // At most 50 lines: more would be a wall, not marks (and a wrong rate must not cost millions).
        Some(p) if p > 0.0 && p < rate / 2.0 => {
            (1..=50).map(|k| k as f64 * p).take_while(|f| *f <= rate / 2.0).collect()
        }
        _ => vec![],
    }
}

/// Names of the spectra, in [`PlotData::spectra`]'s order.
pub(super) const SPECTRUM_NAMES: [&str; 3] = ["rotor 1 command", "pitch command u", "pitch sliding surface s"];

/// The series drawn, each with its spectrum.
pub(super) fn spectra(d: &PlotData, rate: f64) -> Vec<(&'static str, Vec<(f64, f64)>)> {
    SPECTRUM_NAMES
        .iter()
        .zip(&d.spectra)
        .filter(|(_, tail)| has_spectrum(tail))
        .map(|(name, tail)| (*name, spectrum(&tail.0.iter().copied().collect::<Vec<f64>>(), rate)))
        .collect()
}

/// The largest peak of `s` (Hz, log10 amplitude) in the upper half of the band and clear of the
/// loop harmonics `h` (a tenth of the harmonics' spacing either side, their skirts): where a law's
/// own chattering shows (it switches within a few samples), rather than the flight's dynamics
/// (low) or the outer loop's updates. A peak is the largest value within 2 Hz either side.
pub(super) fn peak_off_harmonics(s: &[(f64, f64)], h: &[f64], rate: f64) -> Option<(f64, f64)> {
    // The bins' spacing, from two neighbours: the first bin alone is no spacing when the spectrum
    // starts at 0 Hz, and 2 Hz / 1e-9 Hz made every peak test scan the whole spectrum (a
    // realtime run's recorder stalled on it for minutes).
    let bin = match s {
        [a, b, ..] => (b.0 - a.0).abs(),
        _ => 1.0,
    }
    .max(1e-6);
    let clear = h.first().map_or(0.0, |f| 0.1 * f).max(3.0 * bin);
    let near = |f: f64| h.iter().any(|x| (f - x).abs() <= clear);
    let reach = ((2.0 / bin).ceil() as usize).clamp(1, s.len().max(1));
    let is_peak = |i: usize| {
        let (lo, hi) = (i.saturating_sub(reach), (i + reach).min(s.len() - 1));
        s[lo..=hi].iter().all(|q| q.1 <= s[i].1)
    };
    (0..s.len())
        .filter(|&i| s[i].0 >= rate / 4.0 && !near(s[i].0) && is_peak(i))
        .map(|i| s[i])
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

/// What the spectrum's key says: where the samples come from, what the dashed lines are, and
/// where each series' largest peak off them lies.
pub(super) fn spectrum_notes(d: &PlotData, setup: &RunSetup) -> Vec<String> {
    let rate = spectrum_rate(d, setup);
    let harmonics = loop_harmonics(setup, rate);
    let mut notes = vec![format!(
        "Sampled once per attitude-loop cycle ({rate:.0} Hz; Nyquist {:.0} Hz): that loop's rate and harmonics fold onto 0 Hz.",
        rate / 2.0
    )];
    if let (Some(p), false) = (setup.position_hz, harmonics.is_empty()) {
        notes.push(format!(
            "Dashed: the {p:.0} Hz position loop and its harmonics (its new setpoint every {:.0} ms); they are not chattering.",
            1e3 / p
        ));
    }
    let peaks: Vec<String> = spectra(d, rate)
        .iter()
        .filter_map(|(name, s)| {
            peak_off_harmonics(s, &harmonics, rate)
                .map(|(f, a)| format!("{name} {f:.0} Hz ({:.1} decades below its top)", -a))
        })
        .collect();
    if !peaks.is_empty() {
        notes.push(format!(
            "Chattering shows off those lines in the upper half of the band; largest peak there (dots): {}.",
            peaks.join("; ")
        ));
    }
    notes
}

pub(super) fn draw_spectra(d: &PlotData, setup: &RunSetup, notes: &[String], root: &Root) -> Result<()> {
    let rate = spectrum_rate(d, setup);
    let harmonics = loop_harmonics(setup, rate);
    let mut lines = vec![];
    for (i, (name, s)) in spectra(d, rate).into_iter().enumerate() {
        if let Some(peak) = peak_off_harmonics(&s, &harmonics, rate) {
            lines.push(Line {
                label: format!("peak of {name}"),
                points: vec![peak],
                color: COLORS[i],
                stroke: Stroke::Circle,
            });
        }
        lines.insert(i, Line { label: name.to_string(), points: s, color: COLORS[i], stroke: Stroke::Solid });
    }
    let mut p = Panel::new("frequency (Hz)", "log10 (amplitude / largest)", 1.0, lines);
    p.x_range = Some((0.0, rate / 2.0));
    p.marks = harmonics.iter().map(|f| (*f, format!("{f:.0} Hz"))).collect();
    stacked(root, &setup.title("Amplitude spectra at the attitude rate"), notes, &[p])
}

/// Samples in each segment the spectrum averages (Welch's method): 16.4 s at 1 kHz, a bin of
/// 0.061 Hz (a pixel of the plot is 0.4 Hz). A fixed length keeps the work and the memory of a
/// spectrum the same for a minute's flight and an hour's (decision 0037).
pub(super) const SEGMENT: usize = 1 << 14;

/// The amplitude spectrum of `x` sampled at `rate_hz`, as `(Hz, log10(amplitude / peak))`: the
/// root of the mean power of Hann-windowed segments of [`SEGMENT`] samples (each its mean
/// removed) overlapping by half, the last ones of `x`; a series shorter than a segment is one
/// segment of the largest power of two it holds.
pub(super) fn spectrum(x: &[f64], rate_hz: f64) -> Vec<(f64, f64)> {
    use rustfft::{FftPlanner, num_complex::Complex};
    if x.len() < 4 {
        return vec![];
    }
    let n = if x.len() >= SEGMENT { SEGMENT } else { 1 << x.len().ilog2() };
    let hop = n / 2;
    let segments = (x.len() - n) / hop + 1;
    let first = x.len() - (n + (segments - 1) * hop);
    let fft = FftPlanner::new().plan_fft_forward(n);
    let hann: Vec<f64> = (0..n).map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / n as f64).cos()).collect();
    let mut power = vec![0.0; n / 2 - 1];
    let mut buf: Vec<Complex<f64>> = Vec::with_capacity(n);
    for k in 0..segments {
        let segment = &x[first + k * hop..][..n];
        let mean = segment.iter().sum::<f64>() / n as f64;
        buf.clear();
        buf.extend(segment.iter().zip(&hann).map(|(v, w)| Complex::new((v - mean) * w, 0.0)));
        fft.process(&mut buf);
        for (p, c) in power.iter_mut().zip(&buf[1..n / 2]) {
            *p += c.norm_sqr();
        }
    }
    let amp: Vec<f64> = power.iter().map(|p| (p / segments as f64).sqrt()).collect();
    let peak = amp.iter().cloned().fold(1e-300, f64::max);
    amp.iter().enumerate().map(|(k, a)| ((k + 1) as f64 * rate_hz / n as f64, (a / peak).max(1e-12).log10())).collect()
}
