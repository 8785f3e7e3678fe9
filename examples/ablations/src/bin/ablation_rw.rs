//! RW, random weights (Eq. 11): OPRIDE against OPRIDE on the unweighted segments, and with
//! Rademacher instead of clipped Gaussian weights (Fig. 10's variants).

use oprl_baselines::{MethodConfig, QuerySpec, RewardSpec};
use query_strategy::{RandomWeights, WeightScheme};

fn main() -> anyhow::Result<()> {
    let options = ablations::Options::from_args()?;
    // ANCHOR: switch
    let opride = MethodConfig::resolve("opride")?;
    let with_weights = |name: &str, rw: Option<RandomWeights>| -> anyhow::Result<MethodConfig> {
        let mut m = opride.clone();
        m.name = name.into();
        if let RewardSpec::Learned {
            queries: QuerySpec::Opride(modules),
            ..
        } = &mut m.reward
        {
            modules.random_weights = rw; // None: the base segments, unweighted
        }
        m.validate()?;
        Ok(m)
    };
    let no_rw = with_weights("opride-without-rw", None)?;
    let rademacher = with_weights(
        "opride-rademacher",
        Some(RandomWeights {
            scheme: WeightScheme::Rademacher,
            ..RandomWeights::default()
        }),
    )?;
    // ANCHOR_END: switch
    ablations::compare(&[opride, no_rw], Some(rademacher), options)
}
