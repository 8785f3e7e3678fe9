//! Exact planning and policy evaluation for finite-horizon MDPs with known, deterministic,
//! layered dynamics and state rewards (the didactic chain MDP and other small native envs).

/// A finite-horizon MDP whose states are organised in layers `h = 0 .. horizon`, with known
/// deterministic transitions from layer `h` to layer `h + 1`.
pub trait LayeredMdp {
    /// Number of layers (steps) `H`.
    fn horizon(&self) -> usize;
    /// Number of states in layer `h`.
    fn states(&self, h: usize) -> usize;
    /// Number of actions.
    fn actions(&self) -> usize;
    /// State of layer `h + 1` reached by action `a` from state `s` of layer `h` (`h + 1 < H`).
    fn next(&self, h: usize, s: usize, a: usize) -> usize;
    /// Start states of layer 0, weighted uniformly.
    fn initial_states(&self) -> Vec<usize>;
}

/// A deterministic non-stationary policy: `action(h, s)` for every non-final layer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TabularPolicy {
    table: Vec<Vec<usize>>,
}

impl TabularPolicy {
    /// A policy from a table `table[h][s]` (one row per non-final layer).
    pub fn from_table(table: Vec<Vec<usize>>) -> Self {
        Self { table }
    }

    /// Action at state `s` of layer `h` (`h + 1 < H`).
    pub fn action(&self, h: usize, s: usize) -> usize {
        self.table[h][s]
    }

    /// The table, one row per non-final layer.
    pub fn table(&self) -> &[Vec<usize>] {
        &self.table
    }
}

/// Rewards per state, `rewards[h][s]`.
pub type StateRewards = Vec<Vec<f64>>;

/// Backward induction: `V_h(s) = r_h(s) + max_a V_{h+1}(next(h, s, a))`, `V_H = 0`.
/// Returns the greedy policy (ties broken towards the lowest action) and `V_h(s)`.
pub fn plan<M: LayeredMdp + ?Sized>(
    mdp: &M,
    rewards: &StateRewards,
) -> (TabularPolicy, StateRewards) {
    let h_max = mdp.horizon();
    let mut values: StateRewards = rewards.clone();
    let mut table = vec![Vec::new(); h_max.saturating_sub(1)];
    for h in (0..h_max.saturating_sub(1)).rev() {
        let mut row = Vec::with_capacity(mdp.states(h));
        for s in 0..mdp.states(h) {
            let (mut best_a, mut best_v) = (0, f64::NEG_INFINITY);
            for a in 0..mdp.actions() {
                let v = values[h + 1][mdp.next(h, s, a)];
                if v > best_v {
                    (best_a, best_v) = (a, v);
                }
            }
            values[h][s] += best_v;
            row.push(best_a);
        }
        table[h] = row;
    }
    (TabularPolicy { table }, values)
}

/// `V^π_h(s)` of a policy under `rewards`.
pub fn evaluate<M: LayeredMdp + ?Sized>(
    mdp: &M,
    policy: &TabularPolicy,
    rewards: &StateRewards,
) -> StateRewards {
    let h_max = mdp.horizon();
    let mut values = rewards.clone();
    for h in (0..h_max.saturating_sub(1)).rev() {
        for s in 0..mdp.states(h) {
            let next = mdp.next(h, s, policy.action(h, s));
            values[h][s] += values[h + 1][next];
        }
    }
    values
}

/// Mean of layer-0 values over the initial states.
pub fn initial_value<M: LayeredMdp + ?Sized>(mdp: &M, values: &StateRewards) -> f64 {
    let starts = mdp.initial_states();
    starts.iter().map(|&s| values[0][s]).sum::<f64>() / starts.len().max(1) as f64
}

/// Sub-optimality `V*(s₁) − V^π(s₁)` under `rewards`, averaged over the initial states.
pub fn suboptimality<M: LayeredMdp + ?Sized>(
    mdp: &M,
    policy: &TabularPolicy,
    rewards: &StateRewards,
) -> f64 {
    let (_, optimal) = plan(mdp, rewards);
    let v_pi = evaluate(mdp, policy, rewards);
    initial_value(mdp, &optimal) - initial_value(mdp, &v_pi)
}
