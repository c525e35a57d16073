//! `pipeline`: robot kinematic calibration from 3D-scanner point clouds.
// product code: a function over 80 lines (clippy.toml) is split by its steps, or says why
// it is one piece with #[expect(clippy::too_many_lines, reason = "…")] (tests may be long)
#![warn(clippy::too_many_lines)]
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use calib::planning::{CandidateMethod, Criterion, Pairing};
use clap::{Parser, Subcommand};
mod terminal;

use pipeline::{
    align, analyze, bag, cache, commit, compensate, export, import, plan, report, run, session,
    simulate, watch,
};

#[derive(Parser)]
#[command(
    name = "pipeline",
    version,
    about = "Robot kinematic calibration from 3D-scanner point clouds"
)]
struct Cli {
    /// only errors
    #[arg(short, long, global = true)]
    quiet: bool,
    /// one line per scan
    #[arg(short, long, global = true)]
    verbose: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Turn a session folder into a calibrated robot, tables and a report
    Run {
        /// session folder (session.toml, robot.toml, joints.csv, scans/)
        session: PathBuf,
        /// output folder [default: data/derived/<session name>]
        #[arg(long)]
        out: Option<PathBuf>,
        /// parallel marker workers (each holds one point cloud)
        #[arg(long, default_value_t = default_jobs())]
        jobs: usize,
        /// ignore the cache and redo every stage
        #[arg(long)]
        force: bool,
    },
    /// Write a realistic simulated session (and its truth, kept apart)
    Simulate(simulate::SimulateOptions),
    /// Write the calibrated robot as a Denavit–Hartenberg table (standard or modified)
    Export(export::ExportArgs),
    /// Has the robot changed? Two calibrations of one robot tested against each other
    Compare(pipeline::compare::CompareArgs),
    /// Run every session under a folder (through each one's cache) and write the fleet's tables
    /// (sessions.parquet, changes.parquet, parameters/ in Hive layout) and fleet.html
    Fleet(pipeline::fleet::FleetArgs),
    /// Correct joint targets planned with the nominal model so that the calibrated model reaches
    /// where the nominal said
    Compensate(compensate::CompensateArgs),
    /// Make a centres session from a motion-capture table (joint values, a tracked body on the
    /// tip, optionally a reference body on the base)
    ImportMocap(import::MocapArgs),
    /// Turn a ROS 2 bag (MCAP) into a session: a scan and a joints row at each stop of the arm
    ImportBag(bag::BagArgs),
    /// Identifiability of a robot under each measurement method
    Analyze(AnalyzeCommand),
    /// Align SOURCE onto TARGET by ICP and print the transform (source to target)
    Align(AlignCommand),
    /// Choose the joint configurations to scan, and predict the accuracy they give
    Plan(PlanCommand),
    /// Watch a session folder as it fills: each scan judged as it lands, the accuracy so far and
    /// the next configuration to scan (Ctrl-C to stop)
    Watch(WatchCommand),
    /// Regenerate report.html and summary.json of an output folder from its tables
    Report {
        /// output folder of `pipeline run` (holds markers.parquet, distances.parquet, identification.json)
        out_dir: PathBuf,
    },
}

/// The options of `pipeline analyze`.
#[derive(clap::Args)]
struct AnalyzeCommand {
    /// robot.toml or a URDF (with --base-link, --tip-link), or use --robot youbot
    robot_file: Option<PathBuf>,
    #[command(flatten)]
    chain: import::ChainArgs,
    /// built-in preset: youbot
    #[arg(long)]
    robot: Option<String>,
    /// pairs per method
    #[arg(long, default_value_t = 60)]
    pairs: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long)]
    json: bool,
}

/// The options of `pipeline align`.
#[derive(clap::Args)]
struct AlignCommand {
    source: PathBuf,
    target: PathBuf,
    /// 4×4 row-major initial transform, source to target
    #[arg(long)]
    init: Option<PathBuf>,
    /// correspondence distance(s), coarse to fine, in the files' unit
    #[arg(long = "max-distance", num_args = 1..)]
    max_distance: Vec<f64>,
    /// point-to-point instead of point-to-plane
    #[arg(long)]
    point_to_point: bool,
    /// iterations per stage
    #[arg(long, default_value_t = 30)]
    max_iterations: usize,
    /// length unit of the files (mm, cm, m or in); distances given and printed are in it
    #[arg(long, default_value = "mm")]
    unit: units::LengthUnit,
    #[arg(long)]
    json: bool,
}

/// The options of `pipeline plan`.
#[derive(clap::Args)]
struct PlanCommand {
    /// robot.toml or a URDF (with --base-link, --tip-link), or use --robot youbot
    robot_file: Option<PathBuf>,
    #[command(flatten)]
    chain: import::ChainArgs,
    /// built-in preset: youbot
    #[arg(long)]
    robot: Option<String>,
    /// configurations to choose
    #[arg(long, default_value_t = 32)]
    scans: usize,
    /// candidate configurations to choose from
    #[arg(long, default_value_t = 100)]
    candidates: usize,
    /// observability index to maximise
    #[arg(long, value_enum, ignore_case = true, default_value_t = Criterion::O1)]
    criterion: Criterion,
    /// where the candidates come from (paper: the paper's measurement scheme)
    #[arg(long, value_enum, default_value_t = CandidateMethod::Random)]
    method: CandidateMethod,
    /// kept off every joint limit, degrees
    #[arg(long, default_value_t = 5.0)]
    margin: f64,
    /// pairs the run will use
    #[arg(long, value_enum, default_value_t = Pairing::All)]
    pairs: Pairing,
    /// instrument stations (scanner or tracker placements, fixture placements) the scans are
    /// split into, in consecutive blocks; distances only within a station. With more than
    /// one, scan ids are `s<station>-<nnnn>` (scans/s1/…, or centres.csv frame s1)
    #[arg(long, default_value_t = 1)]
    frames: usize,
    /// σ of each coordinate of a fitted marker centre, mm (a 12.7 mm sphere fitted to ~5000
    /// points with 0.02 mm scanner noise gives about 0.002 mm)
    #[arg(long, default_value_t = 0.002)]
    noise: f64,
    /// joint repeatability, degrees (σ)
    #[arg(long, default_value_t = 0.001)]
    joint_noise_deg: f64,
    /// plan for the compliance family too (docs/model.md section 8): each loaded joint's
    /// compliance is a parameter of the selection, and its σ is predicted. The masses: the
    /// URDF's <inertial>s, robot.toml's mass_kg/com, or the ur-like preset's
    #[arg(long)]
    compliance: bool,
    /// gravity in the robot's base frame, x,y,z (with --compliance)
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        default_value = "0,0,-1",
        requires = "compliance"
    )]
    gravity_direction: Vec<f64>,
    /// a payload on the tip, kg (with --compliance; session.toml's [payload] mass_kg)
    #[arg(long, requires = "compliance")]
    payload_kg: Option<f64>,
    /// the payload's centre of mass, mm, x,y,z: tip_link's frame (URDF robot), base frame at
    /// home (robot.toml), as session.toml's [payload] com (default the tip's origin)
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        requires = "payload_kg"
    )]
    payload_com: Option<Vec<f64>>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// unit of the angles written: deg or rad
    #[arg(long, default_value = "deg")]
    joint_unit: session::AngleUnit,
    /// the joints.csv to write
    #[arg(long)]
    out: PathBuf,
}

/// The options of `pipeline watch`.
#[derive(clap::Args)]
struct WatchCommand {
    /// the session folder (session.toml, robot.toml, joints.csv, scans/)
    session: PathBuf,
    /// output folder (default: data/derived/<session name>)
    #[arg(long)]
    out: Option<PathBuf>,
    /// "enough" once the predicted distance RMS is at most this, mm
    #[arg(long)]
    target_rms: Option<f64>,
    /// a file is taken once its size and time have not changed for this long, ms
    #[arg(long, default_value_t = 1000)]
    settle_ms: u64,
    /// how often the folder is looked at, ms
    #[arg(long, default_value_t = 200)]
    poll_ms: u64,
    /// candidate configurations the next one is chosen from
    #[arg(long, default_value_t = 100)]
    candidates: usize,
    /// marker-fitting workers
    #[arg(long, default_value_t = default_jobs())]
    jobs: usize,
}

fn default_jobs() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

/// Exit code of an internal error (a panic): Rust's own, distinct from 1 (an input problem).
const BUG_EXIT: u8 = 101;

/// The last resort: an internal panic becomes one line on stderr that says it is a bug, with the
/// backtrace only under `-v`. Every input problem is an `Err` well before this; the fuzz test of
/// issue 12 checks that none reaches it.
fn install_panic_hook(verbose: bool) {
    std::panic::set_hook(Box::new(move |info| {
        // a third-party scan decoder's panic on a corrupt file: the reader makes it that file's
        // error (registration::read_scan_bytes)
        if registration::in_foreign_decoder() {
            return;
        }
        let payload = info.payload();
        let msg = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "(no message)".into());
        let place = info
            .location()
            .map(|l| format!(" at {}:{}", l.file(), l.line()))
            .unwrap_or_default();
        let _ = writeln!(std::io::stderr(),
            "error: internal error (a bug in pipeline {}, please report it with the command and its input): {}{place}{}",
            env!("CARGO_PKG_VERSION"),
            msg.split_whitespace().collect::<Vec<_>>().join(" "),
            if verbose { "" } else { " (run with -v for a backtrace)" }
        );
        if verbose {
            let _ = writeln!(
                std::io::stderr(),
                "{}",
                std::backtrace::Backtrace::force_capture()
            );
        }
    }));
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    install_panic_hook(cli.verbose);
    // the hook has already said what happened; only the exit code is left to set
    let result = match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        // the test of the hook itself (tests/kill_and_disk.rs); see cache.rs for the other faults
        if cfg!(feature = "fault-injection")
            && std::env::var_os("PIPELINE_FAULT").is_some_and(|v| v == "panic")
        {
            panic!("PIPELINE_FAULT=panic: a deliberate internal error");
        }
        dispatch(cli)
    })) {
        Ok(result) => result,
        Err(_) => return ExitCode::from(BUG_EXIT),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // `pipeline run … | head`: whoever reads has what they wanted, which is not an error
        // (ripgrep's convention: quietly, status 0); the outputs were committed before the summary
        Err(e) if is_broken_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            // `{:#}`: the chain on one line, `a: b: c`
            let _ = writeln!(std::io::stderr(), "error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Whether an error is, at its root, a write to a closed pipe.
fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

fn dispatch(cli: Cli) -> Result<()> {
    let quiet = cli.quiet;
    match cli.command {
        Command::Run {
            session,
            out,
            jobs,
            force,
        } => run_command(
            &run::RunOptions {
                session,
                out,
                jobs,
                force,
            },
            quiet,
            cli.verbose,
        ),
        Command::Simulate(opts) => simulate_command(&opts, quiet),
        Command::Export(args) => export::run(&args, &mut shown(quiet)),
        Command::Compare(args) => {
            let compared = pipeline::compare::compare(&args)?;
            pipeline::compare::print(&compared, args.json, &mut std::io::stdout().lock())
        }
        Command::Fleet(args) => fleet_command(&args, quiet),
        Command::Compensate(args) => compensate_command(&args, quiet),
        Command::ImportMocap(args) => import_command(&args, quiet),
        Command::ImportBag(args) => import_bag_command(&args, quiet),
        Command::Analyze(args) => analyze_command(args, quiet),
        Command::Align(args) => align::align(
            &align::AlignArgs {
                source: &args.source,
                target: &args.target,
                init: args.init.as_deref(),
                max_distances: args.max_distance,
                point_to_point: args.point_to_point,
                max_iterations: args.max_iterations,
                json: args.json,
                unit: args.unit,
            },
            &mut std::io::stdout().lock(),
        ),
        Command::Plan(args) => plan_command(args, quiet),
        Command::Watch(args) => watch_command(args),
        Command::Report { out_dir } => report_command(&out_dir, quiet),
    }
}

/// `pipeline run`, and its summary unless `--quiet`.
fn run_command(opts: &run::RunOptions, quiet: bool, verbose: bool) -> Result<()> {
    let summary = run::run(opts, &terminal::Terminal::new(quiet, verbose))?;
    if !quiet {
        run::print_summary(&mut std::io::stdout().lock(), &summary, verbose)?;
    }
    // a self-report that contradicts itself is said on stderr too, even with --quiet
    if let Some(why) = summary.accuracy.as_ref().and_then(|a| a.defect.as_ref()) {
        let _ = writeln!(
            std::io::stderr(),
            "warning: {}: the accuracy cannot stand ({why}); the nominal robot was kept",
            summary.out_dir.join("identification.json").display()
        );
    }
    Ok(())
}

/// Where a command's text goes: stdout, or nowhere under `--quiet`.
fn shown(quiet: bool) -> Box<dyn std::io::Write> {
    if quiet {
        Box::new(std::io::sink())
    } else {
        Box::new(std::io::stdout().lock())
    }
}

/// `pipeline fleet`: a line on stderr as each session ends, the summary on stdout.
fn fleet_command(args: &pipeline::fleet::FleetArgs, quiet: bool) -> Result<()> {
    let line = |r: &pipeline::fleet::SessionRow, k: usize, n: usize| {
        if quiet {
            return;
        }
        let what = match (r.status, r.calibrated_rms) {
            (s, Some(rms)) if s.calibrated() => format!(
                "{} ({}{}): calibrated RMS {rms:.4} mm{}",
                s.as_str(),
                r.robot_id.as_deref().unwrap_or("?"),
                r.date
                    .as_deref()
                    .map_or(String::new(), |d| format!(", {d}")),
                if r.ran { "" } else { ", cached" }
            ),
            (s, _) => format!("{}: {}", s.as_str(), r.message.as_deref().unwrap_or("")),
        };
        eprintln!("[{k}/{n}] {}: {what}", r.session);
    };
    let done = pipeline::fleet::fleet(args, &line)?;
    if !quiet {
        let calibrated = done.rows.iter().filter(|r| r.status.calibrated()).count();
        let changed = done
            .changes
            .iter()
            .filter(|c| c.changed == Some(true))
            .count();
        let mut out = std::io::stdout().lock();
        let ran = done.rows.iter().filter(|r| r.ran).count();
        let plural = |n: usize| if n == 1 { "" } else { "s" };
        writeln!(
            out,
            "{} session{}: {calibrated} calibrated ({ran} run, {} from their cache), {} not; {} comparison{} of consecutive sessions, {changed} changed",
            done.rows.len(),
            plural(done.rows.len()),
            calibrated.saturating_sub(ran),
            done.rows.len() - calibrated,
            done.changes.len(),
            plural(done.changes.len()),
        )?;
        for c in done.changes.iter().filter(|c| c.changed == Some(true)) {
            writeln!(
                out,
                "  {}: {} → {} changed ({:.1}σ){}",
                c.robot_id,
                c.session_a,
                c.session_b,
                c.sigma.unwrap_or(f64::NAN),
                c.joints
                    .as_deref()
                    .map_or(String::new(), |j| format!(": {j}"))
            )?;
        }
        writeln!(
            out,
            "wrote {} (sessions.parquet, changes.parquet, parameters/, fleet.html){}",
            args.out.display(),
            if done.written.is_empty() {
                ": nothing changed"
            } else {
                ""
            }
        )?;
    }
    Ok(())
}

/// `pipeline simulate`.
fn simulate_command(opts: &simulate::SimulateOptions, quiet: bool) -> Result<()> {
    let truth = simulate::simulate(opts)?;
    if !quiet {
        writeln!(
            std::io::stdout(),
            "wrote {} scans to {}",
            truth.scans.len(),
            opts.out.display()
        )?;
    }
    Ok(())
}

/// `pipeline compensate`.
fn compensate_command(args: &compensate::CompensateArgs, quiet: bool) -> Result<()> {
    let done = compensate::run(args)?;
    if !quiet {
        writeln!(
            std::io::stdout(),
            "compensated {} targets ({}): largest change {:.4} {}; {} not converged, {} outside the joint limits, {} bad rows; wrote {}",
            done.targets,
            if done.orientation { "marker position and tool orientation" } else { "marker position" },
            done.largest_change,
            done.unit,
            done.not_converged,
            done.outside_limits,
            done.bad_rows,
            args.out.display()
        )?;
    }
    Ok(())
}

/// `pipeline import-mocap`.
fn import_command(args: &import::MocapArgs, quiet: bool) -> Result<()> {
    let done = import::import_mocap(args)?;
    if !quiet {
        writeln!(
            std::io::stdout(),
            "wrote {} postures ({} incomplete, flagged by the run) in frame `{}` to {}",
            done.postures,
            done.incomplete,
            done.frame,
            args.out.display()
        )?;
    }
    Ok(())
}

/// `pipeline import-bag`, and what it wrote unless `--quiet`.
fn import_bag_command(args: &bag::BagArgs, quiet: bool) -> Result<()> {
    let done = bag::import_bag(args)?;
    if !quiet {
        writeln!(
            std::io::stdout(),
            "wrote {} scans and their joints to {} ({} clouds taken while the joints moved, skipped; {} invalid points dropped)",
            done.scans,
            args.out.display(),
            done.moving,
            done.invalid_points
        )?;
    }
    Ok(())
}

/// `pipeline analyze`: a table, or JSON with `--json`.
fn analyze_command(args: AnalyzeCommand, quiet: bool) -> Result<()> {
    let (model, _) = robot_model(
        args.robot_file,
        &args.chain,
        args.robot.as_deref(),
        quiet,
        session::AngleUnit::Deg,
    )?;
    let report = analyze::analyze(&model, args.pairs, args.seed);
    if args.json {
        writeln!(
            std::io::stdout(),
            "{}",
            serde_json::to_string_pretty(&report)?
        )?;
        Ok(())
    } else {
        analyze::print_table(&mut std::io::stdout().lock(), &report)
    }
}

/// `pipeline plan`: the options in the code's units (rad), the plan, and what it predicts.
fn plan_command(args: PlanCommand, quiet: bool) -> Result<()> {
    let (robot, units) = robot_model(
        args.robot_file.clone(),
        &args.chain,
        args.robot.as_deref(),
        quiet,
        args.joint_unit,
    )?;
    let gravity = if args.compliance {
        let [x, y, z] = args.gravity_direction[..] else {
            anyhow::bail!(
                "--gravity-direction: {:?} is not three numbers x,y,z",
                args.gravity_direction
            );
        };
        let payload = match (args.payload_kg, args.payload_com.as_deref()) {
            (None, _) => None,
            (Some(m), None) => Some((m, [0.0; 3])),
            (Some(m), Some(&[a, b, c])) => Some((m, [a, b, c])),
            (Some(_), Some(v)) => {
                anyhow::bail!("--payload-com: {v:?} is not three numbers x,y,z (mm)")
            }
        };
        Some(plan::gravity_of(
            args.robot_file.as_deref(),
            &args.chain,
            args.robot.as_deref(),
            &robot,
            ([x, y, z], payload),
        )?)
    } else {
        None
    };
    let plan_args = plan::PlanArgs {
        robot,
        options: calib::planning::PlanOptions {
            scans: args.scans,
            candidates: args.candidates,
            criterion: args.criterion,
            method: args.method,
            margin: args.margin.to_radians(),
            seed: args.seed,
            pairing: args.pairs,
            frames: args.frames,
            noise_sigma: args.noise,
            joint_sigma: args.joint_noise_deg.to_radians(),
            gravity,
        },
        out: args.out,
        units,
    };
    let result = plan::plan(&plan_args)?;
    if !quiet {
        plan::print(&mut std::io::stdout().lock(), &result, &plan_args)?;
    }
    Ok(())
}

/// `pipeline watch` (runs until interrupted).
fn watch_command(args: WatchCommand) -> Result<()> {
    if let Some(t) = args.target_rms {
        if !(t.is_finite() && t > 0.0) {
            anyhow::bail!("--target-rms: {t} is not a positive length (mm)");
        }
    }
    watch::watch(
        &watch::WatchArgs {
            session: args.session,
            out: args.out,
            target_rms: args.target_rms,
            settle: std::time::Duration::from_millis(args.settle_ms),
            poll: std::time::Duration::from_millis(args.poll_ms.max(10)),
            jobs: args.jobs,
            candidates: args.candidates,
        },
        &mut std::io::stdout(),
    )
}

/// `pipeline report`: report.html and summary.json made again from an output folder's tables,
/// under the run lock, beside copies of the tables, replacing the old ones whole.
fn report_command(out_dir: &std::path::Path, quiet: bool) -> Result<()> {
    if !out_dir.is_dir() {
        anyhow::bail!(
            "{}: not a folder (give the output folder of `pipeline run`)",
            out_dir.display()
        );
    }
    // a run writing there now would give a report of half old, half new tables
    let _lock = cache::RunLock::acquire_existing(
        &out_dir.join(".pipeline"),
        &terminal::Terminal::new(quiet, false),
    )?;
    if _lock.is_none() {
        return report::write_report(out_dir);
    }
    commit::recover(out_dir)?;
    // the report is made beside copies of its tables, then replaces the old one whole
    let mut staged = commit::Commit::begin(out_dir)?;
    for name in [
        "markers.parquet",
        "distances.parquet",
        "identification.json",
    ] {
        let from = out_dir.join(name);
        let to = staged.staging_dir().join(name);
        std::fs::copy(&from, &to).with_context(|| format!("{}: cannot read", from.display()))?;
    }
    report::write_report(staged.staging_dir())?;
    staged.adopt("report.html");
    staged.adopt("summary.json");
    staged.finish()?;
    Ok(())
}

/// Says, for a robot with `[[markers]]`, that analysis and planning measure every marker point in
/// each pair (a laser tracker's reflectors, a marker plate's spheres).
fn with_markers_note(robot: calib::Robot, quiet: bool) -> calib::Robot {
    if !robot.markers.is_empty() && !quiet {
        let _ = writeln!(
            std::io::stderr(),
            "note: every pair measures the robot's {} marker points ({})",
            robot.n_markers(),
            robot.marker_names().join(", ")
        );
    }
    robot
}

/// A robot from a robot.toml, a URDF chain or a built-in preset, and the units of a joints table
/// for it (angles in `angle`; prismatic values in robot.toml's length unit, mm for a URDF).
fn robot_model(
    file: Option<PathBuf>,
    chain: &import::ChainArgs,
    preset: Option<&str>,
    quiet: bool,
    angle: session::AngleUnit,
) -> Result<(calib::Robot, session::JointUnits)> {
    match (file, preset) {
        (Some(path), None) => {
            let (robot, text, urdf) = import::load_robot(&path, chain)?;
            let units = match urdf {
                Some(_) => session::JointUnits::mm(angle),
                None => session::JointUnits::of_robot_toml(angle, &text),
            };
            Ok((with_markers_note(robot, quiet), units))
        }
        (None, Some(name)) => match calib::presets::by_name(name) {
            Some(robot) => Ok((robot, session::JointUnits::mm(angle))),
            None => anyhow::bail!(
                "--robot: unknown preset \"{name}\" (known: {})",
                calib::presets::NAMED.join(", ")
            ),
        },
        (Some(_), Some(_)) => anyhow::bail!("give a robot.toml or --robot, not both"),
        (None, None) => anyhow::bail!("give a robot.toml or --robot youbot"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The planner's option names: each printed name (plan output, defaults in --help) is the
    /// one the command line takes, and no other word is taken.
    #[test]
    fn planning_options_parse_from_their_printed_names() {
        let parse = |args: &[&str]| {
            Cli::try_parse_from(
                ["pipeline", "plan", "--robot", "youbot", "--out", "x.csv"]
                    .iter()
                    .chain(args),
            )
        };
        for c in Criterion::ALL {
            let cli = parse(&["--criterion", &c.to_string()]).unwrap();
            assert!(
                matches!(cli.command, Command::Plan(PlanCommand { criterion, .. }) if criterion == c)
            );
        }
        let cli = parse(&["--criterion", "O4"]).unwrap();
        assert!(matches!(
            cli.command,
            Command::Plan(PlanCommand {
                criterion: Criterion::O4,
                ..
            })
        ));
        assert!(parse(&["--criterion", "o2"]).is_err());
        for m in CandidateMethod::ALL {
            let cli = parse(&["--method", &m.to_string()]).unwrap();
            assert!(
                matches!(cli.command, Command::Plan(PlanCommand { method, .. }) if method == m)
            );
        }
        assert!(parse(&["--method", "grid"]).is_err());
        for p in Pairing::ALL {
            let cli = parse(&["--pairs", &p.to_string()]).unwrap();
            assert!(matches!(cli.command, Command::Plan(PlanCommand { pairs, .. }) if pairs == p));
        }
        assert!(parse(&["--joint-unit", "grad"]).is_err());
        let cli = parse(&[]).unwrap();
        assert!(matches!(
            cli.command,
            Command::Plan(PlanCommand {
                criterion: Criterion::O1,
                method: CandidateMethod::Random,
                pairs: Pairing::All,
                joint_unit: session::AngleUnit::Deg,
                ..
            })
        ));
    }
}
