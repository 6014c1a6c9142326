//! Sparse sampling (Kearns, Mansour and Ng 2002) as an rlbench agent.
//!
//! At every step of the evaluation the agent grows, for each running episode, a tree of depth H
//! through the generative model: every node tries each of the A actions C times, and
//!
//!     Q_d(s, a) = mean over the C samples (r, s') of r + γ · [s' not terminal] · V_{d+1}(s'),
//!     V_d(s)    = max_a Q_d(s, a),    V_H = 0,
//!
//! then plays argmax_a Q_0(root, a). All episodes' trees grow together, one batched `sample`
//! call per tree level (split only where a level exceeds the server's `max_batch`). A decision
//! costs up to Σ_{d=1..H} (A·C)^d samples per episode; once the budget runs out the agent plays
//! the first action. The observation is taken for the state, so the problem must be fully
//! observed (its observation space equal to its state space).
//!
//! Run with `rlbench run --problem mountain-car-v1 --access seeded-generative -- target/release/sparse-sampling`,
//! optionally with `--depth H --width C --discount G`.

use rlbench::{Array, Batch, Error, NdArray, Observe, Session, Space};

/// The planner's settings.
#[derive(Debug, Clone, PartialEq)]
struct Settings {
    /// H: how many levels the tree grows below the root (a lookahead of H steps).
    depth: usize,
    /// C: how many next states are sampled for every (node, action) pair.
    width: usize,
    /// γ used for the backups; `None` takes the problem's discount from the `welcome`.
    discount: Option<f64>,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            depth: 2,
            width: 2,
            discount: None,
        }
    }
}

impl Settings {
    fn from_arguments(mut arguments: impl Iterator<Item = String>) -> Result<Settings, String> {
        let mut settings = Settings::default();
        while let Some(flag) = arguments.next() {
            let value = arguments.next().ok_or(format!("{flag} needs a value"))?;
            let bad = |_| format!("{flag}: cannot read {value:?}");
            match flag.as_str() {
                "--depth" => settings.depth = value.parse().map_err(bad)?,
                "--width" => settings.width = value.parse().map_err(bad)?,
                "--discount" => {
                    settings.discount =
                        Some(value.parse().map_err(|_| format!("{flag}: {value:?}"))?)
                }
                other => {
                    return Err(format!(
                        "unknown option {other}; expected --depth, --width or --discount"
                    ))
                }
            }
        }
        if settings.depth == 0 || settings.width == 0 {
            return Err("--depth and --width must be at least 1".into());
        }
        Ok(settings)
    }
}

/// Seeds for seeded-generative sessions, from the agent's own seed (splitmix64).
struct Seeds(u64);

impl Seeds {
    fn take(&mut self, count: usize) -> Vec<u64> {
        (0..count)
            .map(|_| {
                self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
                let mut z = self.0;
                z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
                z ^ (z >> 31)
            })
            .collect()
    }
}

/// One expanded level: the children of its nodes, child (node i, action a, sample c) at
/// index (i·A + a)·C + c.
struct Level {
    rewards: Vec<f64>,
    /// For each child, its node index on the next level (`None`: terminal, or the last level).
    next: Vec<Option<usize>>,
}

struct Planner {
    settings: Settings,
    discount: f64,
    actions: usize,
    first_action: i64,
    max_batch: usize,
    seeds: Option<Seeds>,
}

impl Planner {
    fn new(session: &Session, settings: Settings) -> Result<Planner, String> {
        let Space::Discrete { n, start } = session.action_space() else {
            return Err("sparse sampling needs a discrete action space".into());
        };
        if session.state_space() != Some(session.observation_space()) {
            return Err("sparse sampling needs the state space (generative access) and a fully observed problem".into());
        }
        let seed = std::env::var(rlbench::session::SEED_VARIABLE)
            .ok()
            .and_then(|seed| seed.parse().ok())
            .unwrap_or(0);
        Ok(Planner {
            discount: settings.discount.unwrap_or(session.discount()),
            settings,
            actions: usize::try_from(*n).map_err(|_| "a negative action count")?,
            first_action: *start,
            max_batch: usize::try_from(session.welcome().limits.max_batch)
                .unwrap_or(usize::MAX)
                .max(1),
            seeds: (session.access() != "generative").then_some(Seeds(seed)),
        })
    }

    /// Every child transition of `states` in one `sample` call (more only past `max_batch`).
    fn expand(
        &mut self,
        session: &mut Session,
        states: &NdArray,
    ) -> Result<(NdArray, Vec<f64>, Vec<bool>), Error> {
        let (actions, width) = (self.actions, self.settings.width);
        let per_node = actions * width;
        let total = states.len() * per_node;
        let (mut next, mut rewards, mut terminal) = (
            Vec::new(),
            Vec::with_capacity(total),
            Vec::with_capacity(total),
        );
        for first in (0..total).step_by(self.max_batch) {
            let children = first..total.min(first + self.max_batch);
            let parents: Vec<usize> = children.clone().map(|child| child / per_node).collect();
            let chosen: Vec<i64> = children
                .clone()
                .map(|child| self.first_action + ((child / width) % actions) as i64)
                .collect();
            let seeds = self.seeds.as_mut().map(|seeds| seeds.take(children.len()));
            let drawn = session.sample(
                &Batch::Array(states.select(&parents)),
                &Array::vector(chosen).into(),
                seeds.as_deref(),
            )?;
            let Batch::Array(states) = drawn.states else {
                return Err(Error::Decode(
                    "states of a single-array space expected".into(),
                ));
            };
            next.push(states);
            rewards.extend_from_slice(drawn.rewards.data());
            terminal.extend_from_slice(drawn.terminal.data());
        }
        Ok((concatenate(next)?, rewards, terminal))
    }

    /// The greedy action at the root of each tree.
    fn plan(&mut self, session: &mut Session, roots: &NdArray) -> Result<Vec<i64>, Error> {
        let mut levels = Vec::with_capacity(self.settings.depth);
        let mut states = roots.clone();
        for depth in 0..self.settings.depth {
            let (children, rewards, terminal) = self.expand(session, &states)?;
            let last = depth + 1 == self.settings.depth;
            let mut expanded = Vec::new();
            let next = terminal
                .iter()
                .enumerate()
                .map(|(child, &ends)| {
                    (!ends && !last).then(|| {
                        expanded.push(child);
                        expanded.len() - 1
                    })
                })
                .collect();
            levels.push(Level { rewards, next });
            if expanded.is_empty() {
                break;
            }
            states = children.select(&expanded);
        }
        let mut values: Vec<f64> = Vec::new();
        let mut choices = Vec::new();
        for level in levels.iter().rev() {
            let q = self.backup(level, &values);
            choices = q.iter().map(|row| argmax(row)).collect();
            values = q.iter().map(|row| row[argmax(row)]).collect();
        }
        Ok(choices
            .into_iter()
            .map(|action| self.first_action + action as i64)
            .collect())
    }

    /// Q(node, a) for every node of a level, from the values of the level below.
    fn backup(&self, level: &Level, below: &[f64]) -> Vec<Vec<f64>> {
        let width = self.settings.width;
        level
            .rewards
            .chunks(self.actions * width)
            .zip(level.next.chunks(self.actions * width))
            .map(|(rewards, next)| {
                (0..self.actions)
                    .map(|action| {
                        let samples = action * width..(action + 1) * width;
                        let total: f64 = samples
                            .map(|child| {
                                rewards[child]
                                    + next[child].map_or(0.0, |node| self.discount * below[node])
                            })
                            .sum();
                        total / width as f64
                    })
                    .collect()
            })
            .collect()
    }

    fn act(&mut self, session: &mut Session, observe: &Observe) -> Result<Batch, Error> {
        let Batch::Array(roots) = &observe.observations else {
            return Err(Error::Decode(
                "observations of a single-array space expected".into(),
            ));
        };
        let actions = match self.plan(session, roots) {
            Ok(actions) => actions,
            Err(Error::BudgetExhausted(_)) => vec![self.first_action; roots.len()],
            Err(other) => return Err(other),
        };
        Ok(Array::vector(actions).into())
    }
}

fn argmax(row: &[f64]) -> usize {
    (0..row.len()).fold(
        0,
        |best, index| if row[index] > row[best] { index } else { best },
    )
}

/// Joins batches along the first axis (one batch unless a level was split at `max_batch`).
fn concatenate(parts: Vec<NdArray>) -> Result<NdArray, Error> {
    fn join<T: rlbench::Element>(a: &Array<T>, b: &Array<T>) -> Array<T> {
        let mut shape = a.shape().to_vec();
        shape[0] += b.len();
        Array::new(shape, [a.data(), b.data()].concat()).expect("rows of one space have one shape")
    }
    let mut parts = parts.into_iter();
    let first = parts
        .next()
        .ok_or_else(|| Error::Decode("no batch to join".into()))?;
    parts.try_fold(first, |joined, part| match (&joined, &part) {
        (NdArray::Float64(a), NdArray::Float64(b)) => Ok(join(a, b).into()),
        (NdArray::Float32(a), NdArray::Float32(b)) => Ok(join(a, b).into()),
        (NdArray::Int64(a), NdArray::Int64(b)) => Ok(join(a, b).into()),
        _ => Err(Error::Decode(format!(
            "cannot join {:?} states after a split batch",
            part.dtype()
        ))),
    })
}

fn main() {
    let settings = Settings::from_arguments(std::env::args().skip(1)).unwrap_or_else(|why| {
        eprintln!("sparse-sampling: {why}");
        std::process::exit(2);
    });
    let outcome = rlbench::Options::new().connect().and_then(|mut session| {
        let mut planner = Planner::new(&session, settings).map_err(Error::Usage)?;
        let record = session.evaluate(|session, observe| planner.act(session, observe))?;
        eprintln!(
            "sparse-sampling: score {} over {} episodes, {} samples",
            record.score, record.episodes, record.samples_used
        );
        session.close()
    });
    if let Err(error) = outcome {
        eprintln!("sparse-sampling: {error}");
        std::process::exit(1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planner(actions: usize, width: usize, discount: f64) -> Planner {
        Planner {
            settings: Settings {
                depth: 2,
                width,
                discount: Some(discount),
            },
            discount,
            actions,
            first_action: 0,
            max_batch: 4,
            seeds: None,
        }
    }

    #[test]
    fn backups_average_the_samples_and_discount_the_level_below() {
        let level = Level {
            rewards: vec![1.0, 1.0, 0.0, 0.0],
            next: vec![None, None, Some(0), Some(1)],
        };
        let q = planner(2, 2, 0.5).backup(&level, &[4.0, 2.0]);
        assert_eq!(q, vec![vec![1.0, 1.5]]);
        assert_eq!(argmax(&q[0]), 1);
    }

    #[test]
    fn ties_go_to_the_first_action() {
        assert_eq!(argmax(&[1.0, 1.0, 0.5]), 0);
    }

    #[test]
    fn split_levels_join_in_order() {
        let parts = vec![
            Array::new(vec![1, 2], vec![1.0, 2.0]).unwrap().into(),
            Array::new(vec![2, 2], vec![3.0, 4.0, 5.0, 6.0])
                .unwrap()
                .into(),
        ];
        let joined = concatenate(parts).unwrap();
        assert_eq!(joined.shape(), &[3, 2]);
        assert_eq!(joined.to_f64_vec(), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn settings_come_from_flags() {
        let words = ["--depth", "3", "--width", "4", "--discount", "0.9"].map(String::from);
        let settings = Settings::from_arguments(words.into_iter()).unwrap();
        assert_eq!(
            settings,
            Settings {
                depth: 3,
                width: 4,
                discount: Some(0.9)
            }
        );
        assert!(Settings::from_arguments(["--depth", "0"].map(String::from).into_iter()).is_err());
        assert!(Settings::from_arguments(["--bogus", "1"].map(String::from).into_iter()).is_err());
    }
}
