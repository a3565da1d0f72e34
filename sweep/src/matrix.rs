//! The matrix: every combination of axis values, uncertainty cases and seeds, each a scenario.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use rig_contract::edit::{get_path, set_path};
use rig_contract::rng;
use rig_contract::scenario::{PlantConfig, RunMode, Scenario};

use crate::config::{Corner, SweepFile, SweepMode};

/// Stream of the Monte Carlo draws (keyed by the draw's index).
const UNCERTAINTY_STREAM: u64 = 0x600;

/// One run of the matrix.
#[derive(Debug, Clone)]
pub struct Cell {
    /// Position in the matrix (0-based), stable for a given sweep file.
    pub index: usize,
    /// Its file and folder name (`cells/NAME.toml`, `runs/NAME`): the index zero-padded to the
    /// sweep's [`name_width`], so names sort in cell order.
    pub name: String,
    /// The value chosen on each axis (index into the axis's values).
    pub values: Vec<usize>,
    pub uncertainty: usize,
    pub seed: u64,
    pub scenario: Scenario,
}

impl Cell {
    pub fn place(&self) -> Place {
        Place { index: self.index, values: self.values.clone(), uncertainty: self.uncertainty, seed: self.seed }
    }
}

/// Where a cell sits in the matrix: all that its row of `runs.csv` and its group of the table
/// need (a merge knows it from the sweep alone, without the cells' scenarios).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Place {
    pub index: usize,
    pub values: Vec<usize>,
    pub uncertainty: usize,
    pub seed: u64,
}

/// Digits of a cell's name in a sweep of `cells` cells: four, or as many as the largest index
/// has (`cells/10000.toml` in a sweep of 10,001), so that names sort in cell order at any size.
pub fn name_width(cells: usize) -> usize {
    cells.saturating_sub(1).max(1).to_string().len().max(4)
}

/// The name of cell `index` at `width` digits.
pub fn cell_name(index: usize, width: usize) -> String {
    format!("{index:0width$}")
}

/// Every cell's place, in cell order: the same order [`expand`] makes them in (the first axis
/// slowest, then the axes in order, the uncertainty case, the seed fastest).
pub fn places(f: &SweepFile) -> Vec<Place> {
    let sizes: Vec<usize> = f.axis.iter().map(|a| a.values.len()).collect();
    let (cases, seeds) = (f.case_count() as usize, f.seeds.list());
    let combos: usize = sizes.iter().product();
    let mut out = Vec::with_capacity(combos * cases * seeds.len());
    for combo in 0..combos {
        let values = combo_values(&sizes, combo);
        for uncertainty in 0..cases {
            for &seed in &seeds {
                out.push(Place { index: out.len(), values: values.clone(), uncertainty, seed });
            }
        }
    }
    out
}

/// Combination `combo`'s value on each axis: mixed radix, the first axis slowest.
fn combo_values(sizes: &[usize], combo: usize) -> Vec<usize> {
    let mut values = vec![0; sizes.len()];
    let mut rest = combo;
    for (i, n) in sizes.iter().enumerate().rev() {
        values[i] = rest % n;
        rest /= n;
    }
    values
}

/// An uncertainty case: what the true plant is.
#[derive(Debug, Clone, PartialEq)]
pub struct Case {
    pub name: String,
    /// `None`: the base scenario's own values.
    pub plant: Option<TruePlant>,
}

/// Table 7.1's uncertain quantities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruePlant {
    pub mass_kg: f64,
    pub arm_m: f64,
    /// `Jx = Jy`.
    pub inertia_xy_kg_m2: f64,
    /// Outer disturbance on x and y, m/s^2.
    pub d1: [f64; 2],
    /// Inner disturbance on roll and pitch, rad/s^2.
    pub d2: [f64; 2],
}

impl TruePlant {
    pub fn corner(c: Corner) -> Option<Self> {
        let p = |mass_kg, arm_m, j, d1, d2| Self { mass_kg, arm_m, inertia_xy_kg_m2: j, d1: [d1; 2], d2: [d2; 2] };
        match c {
            Corner::Base => None,
            Corner::Nominal => Some(p(1.0, 0.25, 0.05, 0.0, 0.0)),
            Corner::NominalDisturbance => Some(p(1.0, 0.25, 0.05, 0.2, 1.0)),
            Corner::Light => Some(p(0.5, 0.3, 0.02, -0.3, 0.5)),
            Corner::Worst => Some(p(1.5, 0.2, 0.08, 0.7, 1.5)),
        }
    }

    /// Draw `i` of seed `seed`: each quantity uniform in Table 7.1's box (`m 1 +- 0.5`,
    /// `l 0.25 +- 0.05`, `Jx = Jy 0.05 +- 0.03`, `d1 0.2 +- 0.5` and `d2 1 +- 0.5` per axis).
    pub fn draw(seed: u64, i: u64) -> Self {
        let u = |k: u64| rng::symmetric(seed, UNCERTAINTY_STREAM, i * 8 + k);
        Self {
            mass_kg: 1.0 + 0.5 * u(0),
            arm_m: 0.25 + 0.05 * u(1),
            inertia_xy_kg_m2: 0.05 + 0.03 * u(2),
            d1: [0.2 + 0.5 * u(3), 0.2 + 0.5 * u(4)],
            d2: [1.0 + 0.5 * u(5), 1.0 + 0.5 * u(6)],
        }
    }

    /// Makes this the true plant of `s` (a quadrotor): parameters and constant disturbances.
    pub fn apply(&self, s: &mut Scenario) -> Result<()> {
        let PlantConfig::Quadrotor(q) = &mut s.plant else {
            bail!("uncertainty cases change a quadrotor's parameters; this base has a {} plant", s.plant.kind());
        };
        q.mass_kg = self.mass_kg;
        q.arm_m = self.arm_m;
        q.inertia_kg_m2[0] = self.inertia_xy_kg_m2;
        q.inertia_kg_m2[1] = self.inertia_xy_kg_m2;
        let d = &mut s.disturbance;
        d.outer.x.bias = self.d1[0];
        d.outer.y.bias = self.d1[1];
        d.inner.roll.bias = self.d2[0];
        d.inner.pitch.bias = self.d2[1];
        Ok(())
    }
}

/// The uncertainty cases of a sweep, in order.
pub fn cases(f: &SweepFile) -> Vec<Case> {
    let mut out: Vec<Case> = f
        .uncertainty
        .corners
        .iter()
        .map(|c| Case {
            name: serde_json::to_value(c).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default(),
            plant: TruePlant::corner(*c),
        })
        .collect();
    if let Some(mc) = &f.uncertainty.monte_carlo {
        out.extend(
            (0..mc.draws).map(|i| Case { name: format!("mc{i}"), plant: Some(TruePlant::draw(mc.seed, u64::from(i))) }),
        );
    }
    if out.is_empty() {
        out.push(Case { name: "base".into(), plant: None });
    }
    out
}

fn read_table(path: &Path) -> Result<toml::Table> {
    let src = rig_contract::files::read_text(path).with_context(|| format!("cannot read {}", path.display()))?;
    toml::from_str(&src).map_err(|e| anyhow!("{}: {}", path.display(), e.message()))
}

/// Every cell of the sweep in `file` (whose relative paths resolve against `dir`).
pub fn expand(f: &SweepFile, file: &Path) -> Result<Vec<Cell>> {
    let dir: PathBuf = file.parent().map(Path::to_path_buf).unwrap_or_default();
    let base_path = dir.join(&f.base);
    let base = read_table(&base_path).with_context(|| format!("{}: base", file.display()))?;
    // Each axis value's edits, read once.
    let mut froms = vec![];
    for a in &f.axis {
        let mut per = vec![];
        for v in &a.values {
            per.push(match &v.from {
                Some(p) => {
                    Some(read_table(&dir.join(p)).with_context(|| format!("{}: axis `{}`", file.display(), a.name))?)
                }
                None => None,
            });
        }
        froms.push(per);
    }
    let cases = cases(f);
    let seeds = f.seeds.list();
    let sizes: Vec<usize> = f.axis.iter().map(|a| a.values.len()).collect();
    let combos: usize = sizes.iter().product();
    let total = combos * cases.len() * seeds.len();
    let width = name_width(total);
    let mut cells = Vec::with_capacity(total);
    for combo in 0..combos {
        let values = combo_values(&sizes, combo);
        let mut t = base.clone();
        let mut label = vec![];
        for (ai, vi) in values.iter().enumerate() {
            let (axis, v) = (&f.axis[ai], &f.axis[ai].values[*vi]);
            label.push(format!("{}={}", axis.name, v.name));
            let ctx = || format!("{}: axis `{}` value `{}`", file.display(), axis.name, v.name);
            if let Some(src) = &froms[ai][*vi] {
                for p in &v.take {
                    set_path(&mut t, p, get_path(src, p).cloned()).map_err(|e| anyhow!(e)).with_context(ctx)?;
                }
            }
            for (p, val) in &v.set {
                set_path(&mut t, p, Some(val.clone())).map_err(|e| anyhow!(e)).with_context(ctx)?;
            }
        }
        if let Some(d) = f.duration_s {
            t.insert("duration_s".into(), toml::Value::Float(d));
        }
        let origin =
            format!("{} ({})", file.display(), if label.is_empty() { "base".into() } else { label.join(", ") });
        let src = toml::to_string(&t).context("cannot write a cell's scenario")?;
        // A line would be one of the generated file's, not the sweep's: the cell and field say where.
        let scenario = Scenario::from_toml(&src, &origin).map_err(|mut e| {
            e.line = None;
            e
        })?;
        rig_sim::check_plugins(&scenario).map_err(|e| anyhow!("{origin}: {e}"))?;
        check_external(&scenario, f.mode).map_err(|e| anyhow!("{origin}: {e}"))?;
        for (ui, case) in cases.iter().enumerate() {
            for &seed in &seeds {
                let mut s = scenario.clone();
                s.seed = seed;
                match f.mode {
                    SweepMode::Realtime => s.rig.mode = RunMode::Realtime,
                    SweepMode::Lockstep => s.rig.mode = RunMode::Lockstep,
                    SweepMode::Sim => {}
                }
                if let Some(p) = &case.plant {
                    p.apply(&mut s).with_context(|| format!("{origin}, uncertainty `{}`", case.name))?;
                }
                let name = cell_name(cells.len(), width);
                s.name = format!("{}-{name}", f.name);
                s.validate().map_err(|errs| {
                    let list: Vec<String> = errs.iter().map(|e| format!("{}: {}", e.path, e.message)).collect();
                    anyhow!("{origin}, uncertainty `{}`: {}", case.name, list.join("; "))
                })?;
                cells.push(Cell {
                    index: cells.len(),
                    name,
                    values: values.clone(),
                    uncertainty: ui,
                    seed,
                    scenario: s,
                });
            }
        }
    }
    Ok(cells)
}

/// A cell with an external loop: not in `sim` mode (one process flies every loop there), and
/// with the command that starts it (a sweep starts each run itself; nobody is there to start it).
fn check_external(s: &Scenario, mode: SweepMode) -> Result<(), String> {
    if mode == SweepMode::Sim {
        rig_sim::refuse_external(s)
            .map_err(|e| format!("{e} (set the sweep's mode = \"lockstep\" or \"realtime\")"))?;
    }
    for (role, l) in s.external.iter().flat_map(|e| e.loops()) {
        if l.command.is_empty() {
            return Err(format!(
                "[external] {} loop without a command: a sweep starts every run itself, so it needs the program \
                 to start (external.{}.command = [\"PROGRAM\", \"ARG\", ...])",
                role.key(),
                role.key()
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_keep_their_order_past_four_digits() {
        assert_eq!((name_width(0), name_width(1), name_width(10_000)), (4, 4, 4));
        assert_eq!((name_width(10_001), name_width(100_000), name_width(100_001)), (5, 5, 6));
        for n in [1, 9_999, 10_000, 10_001, 123_457] {
            let w = name_width(n);
            let names: Vec<String> = [0, 1, 9, 9_999.min(n - 1), n / 2, n - 1].map(|i| cell_name(i, w)).to_vec();
            let mut sorted = names.clone();
            sorted.sort();
            assert_eq!(names.iter().map(|s| s.len()).collect::<std::collections::BTreeSet<_>>().len(), 1, "{names:?}");
            assert!(sorted.windows(2).all(|p| p[0] <= p[1]));
            let mut by_index = names.clone();
            by_index.sort_by_key(|s| s.parse::<usize>().unwrap());
            assert_eq!(sorted, by_index, "{n}");
        }
    }

    #[test]
    fn draws_stay_in_the_box_and_repeat() {
        for i in 0..500 {
            let p = TruePlant::draw(3, i);
            assert!((0.5..=1.5).contains(&p.mass_kg) && (0.2..=0.3).contains(&p.arm_m));
            assert!((0.02..=0.08).contains(&p.inertia_xy_kg_m2));
            assert!(p.d1.iter().all(|d| (-0.3..=0.7).contains(d)) && p.d2.iter().all(|d| (0.5..=1.5).contains(d)));
            assert_eq!(p, TruePlant::draw(3, i));
        }
        assert_ne!(TruePlant::draw(3, 0), TruePlant::draw(4, 0));
    }
}
