//! A person answering in the terminal. The pair is summarised (which episode and steps, the
//! weights, a few statistics of the observations and actions) with the returns hidden; the
//! answer is read from the input. Pair it with [`crate::run_query_loop_journaled`] so every
//! answer is on disk the moment it is given.

use std::io::{BufRead, Write};

use rand::rngs::StdRng;

use datasets::{OfflineDataset, PreferenceLabel, PreferencePair, WeightedSegment};

use crate::error::{Error, Result};
use crate::teacher::{Answer, Teacher};

/// A teacher that asks a person: `1` first, `2` second, `=` tie, `s` skip.
pub struct HumanTeacher<R, W> {
    name: String,
    input: R,
    output: W,
}

impl<R: BufRead, W: Write> HumanTeacher<R, W> {
    /// A teacher recorded as `human:<who>` reading answers from `input`, writing prompts to
    /// `output` (stdin and stdout in the terminal).
    pub fn new(who: &str, input: R, output: W) -> Self {
        Self {
            name: format!("human:{who}"),
            input,
            output,
        }
    }

    fn describe(
        &mut self,
        dataset: &OfflineDataset,
        tag: &str,
        item: &WeightedSegment,
    ) -> Result<()> {
        let view = dataset.segment(&item.segment)?;
        let mean = |v: &[f32]| v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len().max(1) as f64;
        let weights = match &item.weights {
            None => "unweighted".to_string(),
            Some(w) => {
                let shown: Vec<String> = w.iter().take(8).map(|x| format!("{x:+.2}")).collect();
                format!(
                    "weights [{}{}]",
                    shown.join(" "),
                    if w.len() > 8 { " …" } else { "" }
                )
            }
        };
        writeln!(
            self.output,
            "  {tag}: {}, {} steps, {weights}; mean observation {:+.3}, mean action {:+.3}",
            item.segment,
            view.len(),
            mean(view.observations()),
            mean(view.actions())
        )
        .map_err(|e| Error::Labeller {
            problem: "writing the prompt".into(),
            source: Some(e),
        })
    }
}

impl<R: BufRead, W: Write> Teacher for HumanTeacher<R, W> {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn answer(
        &mut self,
        dataset: &OfflineDataset,
        pair: &PreferencePair,
        _rng: &mut StdRng,
    ) -> Result<Answer> {
        let io = |e: std::io::Error| Error::Labeller {
            problem: "talking to the terminal".into(),
            source: Some(e),
        };
        writeln!(self.output, "Which segment is better?").map_err(io)?;
        self.describe(dataset, "1", &pair.first)?;
        self.describe(dataset, "2", &pair.second)?;
        loop {
            write!(self.output, "[1] first  [2] second  [=] tie  [s] skip > ").map_err(io)?;
            self.output.flush().map_err(io)?;
            let mut line = String::new();
            if self.input.read_line(&mut line).map_err(io)? == 0 {
                return Err(Error::Labeller {
                    problem: "the input was closed; answers so far are kept".into(),
                    source: None,
                });
            }
            match line.trim() {
                "1" => return Ok(Answer::Label(PreferenceLabel::First)),
                "2" => return Ok(Answer::Label(PreferenceLabel::Second)),
                "=" | "t" | "tie" => return Ok(Answer::Label(PreferenceLabel::Tie)),
                "s" | "skip" => return Ok(Answer::Skip),
                other => writeln!(
                    self.output,
                    "  {other:?} is not an answer; type 1, 2, = or s"
                )
                .map_err(io)?,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use datasets::Segment;
    use rand::SeedableRng;

    #[test]
    fn reads_answers_reprompts_on_nonsense_and_hides_returns() {
        let ds = datasets::testing::tiny();
        let pair = PreferencePair {
            first: Segment::new(0, 0, 2).into(),
            second: WeightedSegment::weighted(Segment::new(1, 1, 2), vec![0.5, -1.0]).unwrap(),
        };
        let mut out = Vec::new();
        let input = std::io::Cursor::new("x\n2\n=\ns\n1\n");
        let mut t = HumanTeacher::new("ada", input, &mut out);
        let mut rng = StdRng::seed_from_u64(0);
        let answers: Vec<Answer> = (0..4)
            .map(|_| t.answer(&ds, &pair, &mut rng).unwrap())
            .collect();
        assert_eq!(
            answers,
            vec![
                Answer::Label(PreferenceLabel::Second),
                Answer::Label(PreferenceLabel::Tie),
                Answer::Skip,
                Answer::Label(PreferenceLabel::First)
            ]
        );
        let e = t.answer(&ds, &pair, &mut rng).unwrap_err();
        assert!(matches!(e, Error::Labeller { .. }), "{e}");
        assert!(e.to_string().contains("input was closed"), "{e}");
        assert_eq!(t.name(), "human:ada");
        let shown = String::from_utf8(out).unwrap();
        assert!(
            shown.contains("\"x\" is not an answer") && shown.contains("weights [+0.50 -1.00]")
        );
        assert!(
            !shown.to_lowercase().contains("return"),
            "returns must stay hidden: {shown}"
        );
    }
}
