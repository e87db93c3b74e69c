//! `gazexr replay`: a recorded trace through the controller, open-loop.

use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::PathBuf;

use anyhow::Context;
use gazexr::trace::TraceSink;

/// Re-run a recorded trace through the controller, open-loop.
///
/// Reads JSON-lines trace records (docs/design.md §7; only `t_s`, `gaze`,
/// `head`, `measured` and `tracker` are read, the rest is recomputed),
/// feeds them to the controller as they come (the encoders are the
/// records' `measured`; a trace with the neck's `neck_*_deg` also gets the
/// neck's commands recomputed from its `head`), and
/// writes one completed line per input line. Use it to try new parameters
/// (--config) on a recorded session. A malformed line stops with its line
/// number and field, exit code 2.
#[derive(clap::Args)]
pub struct ReplayArgs {
    /// Config file overriding the iCub3 defaults.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// The trace to replay (JSON lines); `-` reads standard input.
    #[arg(value_name = "INPUT.jsonl")]
    input: PathBuf,
    /// Where to write the completed trace (default: standard output).
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
}

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let config = super::load_config(args.config.as_deref())?;
    let records = if args.input.as_os_str() == "-" {
        gazexr::trace::read_trace(std::io::stdin().lock())
    } else {
        let file = File::open(&args.input)
            .with_context(|| format!("cannot open trace {}", args.input.display()))?;
        gazexr::trace::read_trace(BufReader::new(file))
    }
    .with_context(|| format!("bad trace {}", args.input.display()))?;
    let completed = gazexr::frontends::replay::replay(&config, &records);
    let mut sink = match &args.out {
        Some(path) => TraceSink::create(path)?,
        None => TraceSink::to_writer("to standard output", BufWriter::new(std::io::stdout())),
    };
    completed.iter().for_each(|r| sink.write(r));
    sink.finish()?;
    if let Some(path) = &args.out {
        eprintln!("replayed {} lines into {}", completed.len(), path.display());
    }
    Ok(())
}
