//! VD, value-difference selection (Eq. 13, in its Eq. 9 form): OPRIDE against uniform pairs
//! from the same randomly weighted pool, and against the printed form of Eq. 13.

use oprl_baselines::{MethodConfig, QuerySpec, RewardSpec};
use query_strategy::VdForm;

fn main() -> anyhow::Result<()> {
    let options = ablations::Options::from_args()?;
    // ANCHOR: switch
    let opride = MethodConfig::resolve("opride")?;
    let with_vd = |name: &str, form: Option<VdForm>| -> anyhow::Result<MethodConfig> {
        let mut m = opride.clone();
        m.name = name.into();
        if let RewardSpec::Learned {
            queries: QuerySpec::Opride(modules),
            ..
        } = &mut m.reward
        {
            modules.value_difference = form; // None: uniform pairs from D_aug
        }
        m.validate()?;
        Ok(m)
    };
    let no_vd = with_vd("opride-without-vd", None)?;
    let printed = with_vd("opride-eq13-printed", Some(VdForm::Eq13Printed))?;
    // ANCHOR_END: switch
    ablations::compare(&[opride, no_vd], Some(printed), options)
}
