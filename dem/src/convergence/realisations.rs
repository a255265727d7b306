//! The study of the number of realisations: the first k seeds of each point against all of
//! them, for the counts a service offers ([`realisation_counts`]).

use super::{
    alpha_estimate, alpha_of, by_group, by_point, f0s, f_posts, relative, Comparison, Cost,
    KnobPoint, KnobStudy, RunRecord, Stats,
};

/// The realisation counts a service studies for `n` realisations: 1, 3, 5, ... below `n`,
/// and `n` itself.
pub fn realisation_counts(n: usize) -> Vec<usize> {
    let mut counts: Vec<usize> = (1..n).step_by(2).collect();
    if n > 0 {
        counts.push(n);
    }
    counts
}

/// The distinct seeds of `runs`, ascending.
fn seeds_of(runs: &[&RunRecord]) -> Vec<u64> {
    let mut s: Vec<u64> = runs.iter().map(|r| r.seed).collect();
    s.sort_unstable();
    s.dedup();
    s
}

/// The runs of the first `k` seeds (ascending) of `runs`.
fn first_seeds<'a>(runs: &[&'a RunRecord], k: usize) -> Vec<&'a RunRecord> {
    let seeds = seeds_of(runs);
    let keep = &seeds[..k.min(seeds.len())];
    runs.iter()
        .copied()
        .filter(|r| keep.binary_search(&r.seed).is_ok())
        .collect()
}

/// The study of the number of realisations: for each count k of `counts` (capped at the
/// largest number of seeds a point has; zero and repeats dropped), the mean over the first k
/// seeds (in ascending order) of each point against the mean over all its seeds, and alpha
/// over the first k seeds of each group against alpha over all. The noise of a point is the
/// all-seed standard error s / sqrt(n) / |m| (the same for every k); cost relative = k / n,
/// and the cost figures are per point (sums over the first k seeds' runs / points). The knob
/// is `realizations`, the finest the largest count. `knob_value` is not used.
pub fn realisations_study(runs: &[RunRecord], counts: &[usize]) -> KnobStudy {
    let all: Vec<&RunRecord> = runs.iter().collect();
    let points = by_point(&all);
    let groups = by_group(&all);
    let n_all = points
        .values()
        .map(|rs| seeds_of(rs).len())
        .max()
        .unwrap_or(0);
    let mut ks: Vec<usize> = counts
        .iter()
        .map(|&k| k.min(n_all))
        .filter(|&k| k > 0)
        .collect();
    ks.sort_unstable();
    ks.dedup();
    let study_points = ks
        .iter()
        .map(|&k| {
            let is_finest = k == n_all;
            let (mut f0, mut f_post, mut alpha) = <(Comparison, Comparison, Comparison)>::default();
            let mut used = 0usize;
            let (mut steps, mut grain_steps, mut wall_s) = (0.0, 0.0, 0.0);
            for rs in points.values() {
                let sub = first_seeds(rs, k);
                used += sub.len();
                for r in &sub {
                    steps += r.steps as f64;
                    grain_steps += r.steps as f64 * r.grains as f64;
                    wall_s += r.wall_s;
                }
                for (c, values, reference) in [
                    (&mut f0, f0s(&sub), f0s(rs)),
                    (&mut f_post, f_posts(&sub), f_posts(rs)),
                ] {
                    let plain = |xs: &[(u64, f64)]| xs.iter().map(|x| x.1).collect::<Vec<f64>>();
                    if let (Some(v), Some(f)) =
                        (Stats::of(&plain(&values)), Stats::of(&plain(&reference)))
                    {
                        // A subset of the same seeds is no paired comparison: no pairs.
                        c.add(v.mean, f.mean, f.se(), &[], &[]);
                    }
                }
            }
            for rs in groups.values() {
                let sub = first_seeds(rs, k);
                if let (Some(a), Some((a_all, se_all))) =
                    (alpha_of(sub.iter().copied()), alpha_estimate(rs))
                {
                    alpha.add(a, a_all, se_all, &[], &[]);
                }
            }
            let n_points = points.len().max(1) as f64;
            KnobPoint {
                value: Some(k as f64),
                is_finest,
                runs: used,
                f0: f0.metric(),
                f_post: f_post.metric(),
                alpha: alpha.metric(),
                cost: Cost {
                    steps: steps / n_points,
                    grain_steps: grain_steps / n_points,
                    wall_s: wall_s / n_points,
                    relative: relative(k as f64, n_all as f64),
                },
            }
        })
        .collect();
    KnobStudy {
        knob: "realizations".to_string(),
        finest: (n_all > 0).then_some(n_all as f64),
        points: study_points,
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{close, run};
    use super::*;

    #[test]
    fn realisation_counts_are_odd_and_end_at_n() {
        assert_eq!(realisation_counts(1), vec![1]);
        assert_eq!(realisation_counts(2), vec![1, 2]);
        assert_eq!(realisation_counts(5), vec![1, 3, 5]);
        assert_eq!(realisation_counts(6), vec![1, 3, 5, 6]);
        assert!(realisation_counts(0).is_empty());
    }

    #[test]
    fn realisations_compare_the_first_seeds_with_all() {
        // One point, seeds 1..=4: F0 = 200, 210, 230, 240 (mean 220, s = 18.257).
        let runs: Vec<RunRecord> = [200.0, 210.0, 230.0, 240.0]
            .iter()
            .enumerate()
            .map(|(i, &f)| run(None, 1.0, 4 - i as u64, f))
            .collect();
        // Seeds sorted ascending: seed 1 has F0 240, seed 2 230, seed 3 210, seed 4 200.
        let s = realisations_study(&runs, &[1, 3, 5]);
        assert_eq!(s.knob, "realizations");
        assert_eq!(s.finest, Some(4.0));
        let ks: Vec<Option<f64>> = s.points.iter().map(|p| p.value).collect();
        assert_eq!(ks, vec![Some(1.0), Some(3.0), Some(4.0)], "5 capped at 4");
        let sd = (((20.0f64).powi(2) * 2.0 + 10.0f64.powi(2) * 2.0) / 3.0).sqrt();
        let noise = sd / 2.0 / 220.0;
        let one = s.points[0].f0.as_ref().unwrap();
        close(one.deviation, 240.0 / 220.0 - 1.0, "k = 1");
        close(one.noise, noise, "all-seed standard error");
        assert!(!one.within_noise);
        let three = s.points[1].f0.as_ref().unwrap();
        close(
            three.bias,
            (240.0 + 230.0 + 210.0) / 3.0 / 220.0 - 1.0,
            "k = 3",
        );
        assert!(three.within_noise);
        let all = &s.points[2];
        assert!(all.is_finest);
        close(all.f0.as_ref().unwrap().deviation, 0.0, "k = n");
        close(s.points[0].cost.relative, 0.25, "1 of 4");
        close(s.points[1].cost.relative, 0.75, "3 of 4");
        close(s.points[1].cost.steps, 3000.0, "steps per point");
        assert_eq!(s.points[1].runs, 3);
        // alpha: v = 1 only, alpha = F0 - 100 per seed.
        let a = s.points[0].alpha.as_ref().unwrap();
        close(a.deviation, 140.0 / 120.0 - 1.0, "alpha k = 1");
        close(a.noise, sd / 2.0 / 120.0, "alpha noise");
    }
}
