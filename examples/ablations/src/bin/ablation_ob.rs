//! OB, the optimistic bonus (Eq. 12): OPRIDE against OPRIDE without the bonus, in the
//! selection values and in IQL's reward (μ instead of μ + kσ).

use oprl_baselines::{MethodConfig, QuerySpec, RewardSpec};
use pref_model::RewardAggregate;

fn main() -> anyhow::Result<()> {
    let options = ablations::Options::from_args()?;
    // ANCHOR: switch
    let opride = MethodConfig::resolve("opride")?;
    let mut no_ob = opride.clone();
    no_ob.name = "opride-without-ob".into();
    if let RewardSpec::Learned {
        queries: QuerySpec::Opride(modules),
        relabel,
        ..
    } = &mut no_ob.reward
    {
        modules.optimism = None; // selection values from r_θi alone
        *relabel = RewardAggregate::Mean; // IQL on μ, not μ + kσ
    }
    no_ob.validate()?;
    // ANCHOR_END: switch
    ablations::compare(&[opride, no_ob], None, options)
}
