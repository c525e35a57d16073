//! `pipeline import-bag`: a rosbag2 recording into a session (SESSION_FORMAT.md, "ROS 2 bags").
//! The bag's MCAP files (the `mcap` crate; rosbag2's default storage since Iron), or its sqlite3
//! `.db3` files (`rusqlite`, SQLite compiled in; the default before), are read twice:
//! first the joint states and the clouds' times, to find the stops, then the clouds taken at a
//! stop, each written as a PLY scan (mm) beside one joints.csv row (joints matched by name).
//!
//! A cloud is taken when the joints stood still around it: over the window from the last joint
//! message at least `settle` seconds before the cloud to the first one after it, every joint
//! moved by at most `still_threshold` (rad, or m for a prismatic joint); its joints are their
//! mean over that window. A cloud taken while the arm moved is skipped and counted. Times are the
//! messages' header stamps where both topics have them, else the bag's receive times.
mod cdr;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use nalgebra::Point3;

use crate::import::{check_new_session, load_robot, robot_file_name, write_session, ChainArgs};
use crate::session::{AngleUnit, SessionConfig};

/// The options of `pipeline import-bag`.
#[derive(clap::Args, Debug)]
pub struct BagArgs {
    /// the rosbag2 folder (metadata.yaml and .mcap or .db3 files), or one .mcap or .db3 file
    pub bag: PathBuf,
    /// robot.toml, or a URDF (then --base-link, --tip-link and --marker say which chain)
    #[arg(long)]
    pub robot: PathBuf,
    #[command(flatten)]
    pub chain: ChainArgs,
    /// the sensor_msgs/msg/JointState topic
    #[arg(long, default_value = "/joint_states")]
    pub joints_topic: String,
    /// the sensor_msgs/msg/PointCloud2 topic of the scanner
    #[arg(long, default_value = "/points")]
    pub cloud_topic: String,
    /// the sphere marker's radius, mm
    #[arg(long)]
    pub radius: f64,
    /// the most a joint may move during a stop: rad (m for a prismatic joint)
    #[arg(long, default_value_t = 1e-4)]
    pub still_threshold: f64,
    /// how long the joints must have stood still before a cloud, s
    #[arg(long, default_value_t = 0.5)]
    pub settle: f64,
    /// the session folder to write
    #[arg(long)]
    pub out: PathBuf,
    /// replace the files of an existing session folder
    #[arg(long)]
    pub force: bool,
}

/// What `import-bag` wrote.
#[derive(Debug)]
pub struct BagImported {
    /// scans written (clouds taken at a stop)
    pub scans: usize,
    /// clouds skipped: taken while the joints moved (or with no joint state around them)
    pub moving: usize,
    /// points dropped as invalid (NaN holes of organised clouds), over all scans
    pub invalid_points: usize,
}

/// A message's time, s: its header stamp, and the bag's receive time.
#[derive(Clone, Copy, Debug)]
struct Times {
    stamp: f64,
    log: f64,
}

/// The bag's files, in name order (a split bag has several), and how they store the messages.
enum Storage {
    /// rosbag2's default since Iron
    Mcap(Vec<PathBuf>),
    /// sqlite3 (`.db3`), the default before
    Sqlite(Vec<PathBuf>),
}

impl Storage {
    fn of(bag: &Path) -> Result<Storage> {
        let has = |p: &Path, ext: &str| p.extension().is_some_and(|e| e.eq_ignore_ascii_case(ext));
        if bag.is_file() {
            let one = vec![bag.to_path_buf()];
            return Ok(if has(bag, "db3") {
                Storage::Sqlite(one)
            } else {
                Storage::Mcap(one)
            });
        }
        let entries = std::fs::read_dir(bag)
            .with_context(|| format!("{}: cannot read the bag folder", bag.display()))?;
        let mut files: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        files.sort();
        let of =
            |ext: &str| -> Vec<PathBuf> { files.iter().filter(|p| has(p, ext)).cloned().collect() };
        let (mcap, db3) = (of("mcap"), of("db3"));
        match (mcap.is_empty(), db3.is_empty()) {
            (false, _) => Ok(Storage::Mcap(mcap)),
            (true, false) => Ok(Storage::Sqlite(db3)),
            (true, true) => bail!("{}: no .mcap or .db3 file in the bag folder", bag.display()),
        }
    }
}

/// Calls `each(topic, times, data)` for every message of the bag's files on `topics`, in the
/// order they were recorded; gives every topic of the bag and its type.
fn for_each_message(
    storage: &Storage,
    topics: &[&str],
    mut each: impl FnMut(&str, Times, &[u8]) -> Result<()>,
) -> Result<BTreeMap<String, String>> {
    // every topic of the bag and its type, for the error of a missing one
    let mut seen = BTreeMap::new();
    match storage {
        Storage::Mcap(files) => {
            for file in files {
                for_each_mcap(file, topics, &mut seen, &mut each)?;
            }
        }
        Storage::Sqlite(files) => {
            for file in files {
                for_each_db3(file, topics, &mut seen, &mut each)?;
            }
        }
    }
    Ok(seen)
}

/// An MCAP file's messages on `topics` (see [`for_each_message`]).
fn for_each_mcap(
    file: &Path,
    topics: &[&str],
    seen: &mut BTreeMap<String, String>,
    each: &mut impl FnMut(&str, Times, &[u8]) -> Result<()>,
) -> Result<()> {
    let bytes = std::fs::read(file)
        .with_context(|| format!("{}: cannot read the bag file", file.display()))?;
    let stream = mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{}: not an MCAP file", file.display()))?;
    for (i, msg) in stream.enumerate() {
        let msg = msg.with_context(|| format!("{}: message {}", file.display(), i + 1))?;
        let topic = &msg.channel.topic;
        if !seen.contains_key(topic) {
            let ty = msg
                .channel
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default();
            seen.insert(topic.clone(), ty);
        }
        if topics.contains(&topic.as_str()) {
            let ty = &seen[topic];
            ensure!(
                msg.channel.message_encoding == "cdr",
                "{}: topic {topic}: message encoding {:?}, not cdr",
                file.display(),
                msg.channel.message_encoding
            );
            let times = Times {
                stamp: 0.0,
                log: msg.log_time as f64 * 1e-9,
            };
            each(topic, times, &msg.data).with_context(|| {
                format!(
                    "{}: topic {topic} ({ty}), message {}",
                    file.display(),
                    i + 1
                )
            })?;
        }
    }
    Ok(())
}

/// A rosbag2 sqlite3 file's messages on `topics` (see [`for_each_message`]): its `topics` and
/// `messages` tables, in the order of the receive times (then of the rows).
fn for_each_db3(
    file: &Path,
    topics: &[&str],
    seen: &mut BTreeMap<String, String>,
    each: &mut impl FnMut(&str, Times, &[u8]) -> Result<()>,
) -> Result<()> {
    use rusqlite::{Connection, OpenFlags};
    let at = file.display();
    let not_a_bag = |e: rusqlite::Error| anyhow::anyhow!("{at}: not a rosbag2 sqlite3 file ({e})");
    let db = Connection::open_with_flags(
        file,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(not_a_bag)?;
    // topic id → name, for the topics asked for
    let mut wanted: BTreeMap<i64, String> = BTreeMap::new();
    let mut stmt = db
        .prepare("SELECT id, name, type, serialization_format FROM topics")
        .map_err(not_a_bag)?;
    let mut rows = stmt.query([]).map_err(not_a_bag)?;
    while let Some(row) = rows.next().map_err(not_a_bag)? {
        let (id, name, ty, format): (i64, String, String, String) = (
            row.get(0).map_err(not_a_bag)?,
            row.get(1).map_err(not_a_bag)?,
            row.get(2).map_err(not_a_bag)?,
            row.get(3).map_err(not_a_bag)?,
        );
        if topics.contains(&name.as_str()) {
            ensure!(
                format == "cdr",
                "{at}: topic {name}: serialization format {format:?}, not cdr"
            );
            wanted.insert(id, name.clone());
        }
        seen.entry(name).or_insert(ty);
    }
    if wanted.is_empty() {
        return Ok(());
    }
    // (the ids are integers the file gave: nothing to quote)
    let ids: Vec<String> = wanted.keys().map(i64::to_string).collect();
    let mut stmt = db
        .prepare(&format!(
            "SELECT id, topic_id, timestamp, data FROM messages WHERE topic_id IN ({}) ORDER BY timestamp, id",
            ids.join(",")
        ))
        .map_err(not_a_bag)?;
    let mut rows = stmt.query([]).map_err(not_a_bag)?;
    while let Some(row) = rows.next().map_err(not_a_bag)? {
        let id: i64 = row.get(0).map_err(not_a_bag)?;
        let read = |e: rusqlite::Error| anyhow::anyhow!("{at}: message id {id}: {e}");
        let topic_id: i64 = row.get(1).map_err(read)?;
        let time: i64 = row.get(2).map_err(read)?;
        let data = row
            .get_ref(3)
            .map_err(read)?
            .as_blob()
            .map_err(|e| read(e.into()))?;
        let topic = &wanted[&topic_id];
        let times = Times {
            stamp: 0.0,
            log: time as f64 * 1e-9,
        };
        each(topic, times, data)
            .with_context(|| format!("{at}: topic {topic} ({}), message id {id}", seen[topic]))?;
    }
    Ok(())
}

/// The joints (in the robot's order) at each joint message with all of them known.
struct JointTrack {
    times: Vec<Times>,
    values: Vec<Vec<f64>>,
}

/// `pipeline import-bag`.
pub fn import_bag(args: &BagArgs) -> Result<BagImported> {
    ensure!(
        args.radius.is_finite() && args.radius > 0.0,
        "--radius: {} is not a sphere radius in mm",
        args.radius
    );
    ensure!(
        args.still_threshold > 0.0 && args.settle >= 0.0,
        "--still-threshold must be > 0 and --settle ≥ 0"
    );
    let robot_name = robot_file_name(&args.robot)?;
    let (robot, robot_text, urdf_table) = load_robot(&args.robot, &args.chain)?;
    let names = robot.joint_names();
    let files = Storage::of(&args.bag)?;
    let bag = args.bag.display().to_string();
    check_new_session(&args.out, args.force)?;

    let (track, clouds) = read_times(&files, &names, args)?;
    // one clock for both topics
    let stamps = track.times.iter().chain(&clouds).all(|t| t.stamp > 0.0);
    let when = |t: &Times| if stamps { t.stamp } else { t.log };
    let joint_times: Vec<f64> = track.times.iter().map(when).collect();
    let stops: Vec<Option<Vec<f64>>> = clouds
        .iter()
        .map(|c| still_at(when(c), &joint_times, &track.values, args))
        .collect();

    // ROS: prismatic joints in m; joints.csv: robot.toml's length unit
    let scale =
        crate::session::JointUnits::of_robot(AngleUnit::Rad, &robot_text, urdf_table.is_some())
            .csv_scale(&robot, 1000.0);
    let (joints_csv, scans, invalid) = write_scans(&files, &stops, &names, &scale, args)?;
    ensure!(
        scans > 0,
        "{bag}: none of the {} clouds on {} came while the joints stood still (threshold {} rad, settle {} s)",
        clouds.len(),
        args.cloud_topic,
        args.still_threshold,
        args.settle
    );

    let mut config = SessionConfig::new(&robot_name, "joints.csv", AngleUnit::Rad);
    config.marker.radius = Some(args.radius);
    config.urdf = urdf_table;
    let from = bag.replace(['\n', '\r'], " ");
    let session_toml = config.to_toml(&format!(
        "written by `pipeline import-bag` from {from} (joint states on {}, clouds on {})",
        args.joints_topic, args.cloud_topic
    ));
    write_session(
        &args.out,
        true,
        &[
            ("joints.csv", joints_csv.as_bytes()),
            (robot_name.as_str(), robot_text.as_bytes()),
            ("session.toml", session_toml.as_bytes()),
        ],
    )?;
    Ok(BagImported {
        scans,
        moving: clouds.len() - scans,
        invalid_points: invalid,
    })
}

/// The first pass: the joint states (in the robot's order, from the first message on that
/// gives them all) and when each cloud came. Both topics must be in the bag.
fn read_times(
    files: &Storage,
    names: &[String],
    args: &BagArgs,
) -> Result<(JointTrack, Vec<Times>)> {
    let mut track = JointTrack {
        times: Vec::new(),
        values: Vec::new(),
    };
    let mut latest: Vec<Option<f64>> = vec![None; names.len()];
    let mut clouds: Vec<Times> = Vec::new();
    let topics = [args.joints_topic.as_str(), args.cloud_topic.as_str()];
    let seen = for_each_message(files, &topics, |topic, mut t, data| {
        if topic == args.joints_topic {
            let js = cdr::joint_state(data)?;
            for (name, v) in js.names.iter().zip(&js.positions) {
                if let Some(k) = names.iter().position(|n| n == name) {
                    latest[k] = Some(*v);
                }
            }
            if let Some(values) = latest.iter().copied().collect::<Option<Vec<f64>>>() {
                t.stamp = js.stamp;
                track.times.push(t);
                track.values.push(values);
            }
        }
        if topic == args.cloud_topic {
            t.stamp = cdr::cloud_stamp(data)?;
            clouds.push(t);
        }
        Ok(())
    })?;
    let bag = args.bag.display();
    for topic in topics {
        if !seen.contains_key(topic) {
            let list: Vec<String> = seen.iter().map(|(t, ty)| format!("{t} ({ty})")).collect();
            bail!("{bag}: no topic {topic} (the bag has: {})", list.join(", "));
        }
    }
    ensure!(
        !track.times.is_empty(),
        "{bag}: topic {}: no message gives every joint of the robot ({})",
        args.joints_topic,
        names.join(", ")
    );
    Ok((track, clouds))
}

/// The second pass: each cloud taken at a stop as `scans/NNNN.ply` (mm), in the order they
/// came; joints.csv's text, the scans written and the invalid points dropped.
fn write_scans(
    files: &Storage,
    stops: &[Option<Vec<f64>>],
    names: &[String],
    scale: &[f64],
    args: &BagArgs,
) -> Result<(String, usize, usize)> {
    let scans_dir = args.out.join("scans");
    std::fs::create_dir_all(&scans_dir)
        .with_context(|| format!("{}: cannot create", scans_dir.display()))?;
    let mut joints_csv = format!("scan,{}\n", names.join(","));
    let (mut k, mut scans, mut invalid) = (0usize, 0usize, 0usize);
    for_each_message(files, &[args.cloud_topic.as_str()], |_, _, data| {
        let stop = stops.get(k).cloned().flatten();
        k += 1;
        let Some(joints) = stop else { return Ok(()) };
        let cloud = cdr::point_cloud(data)?;
        scans += 1;
        invalid += cloud.invalid;
        let id = format!("{scans:04}");
        let points: Vec<Point3<f64>> = cloud
            .points
            .iter()
            .map(|p| Point3::new(p[0], p[1], p[2]) * 1000.0)
            .collect();
        let mut bytes = Vec::new();
        registration::write_ply_binary(&mut bytes, &points, None, registration::PlyScalar::F64)?;
        crate::cache::write_atomic(&scans_dir.join(format!("{id}.ply")), &bytes)?;
        let values: Vec<String> = joints
            .iter()
            .zip(scale)
            .map(|(v, s)| format!("{:?}", v * s))
            .collect();
        let _ = writeln!(joints_csv, "{id},{}", values.join(","));
        Ok(())
    })?;
    Ok((joints_csv, scans, invalid))
}

/// The joints' mean over the window around a cloud at `t` when they stood still in it (see the
/// module's text), else None.
fn still_at(t: f64, times: &[f64], values: &[Vec<f64>], args: &BagArgs) -> Option<Vec<f64>> {
    // the last joint message at least `settle` before, and the first one after the cloud
    let start = times.iter().rposition(|&s| s <= t - args.settle)?;
    let end = start + times[start..].iter().position(|&s| s > t)?;
    let window = &values[start..=end];
    let n = window[0].len();
    let still = (0..n).all(|j| {
        let (lo, hi) = window
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v[j]), hi.max(v[j]))
            });
        hi - lo <= args.still_threshold
    });
    still.then(|| {
        (0..n)
            .map(|j| window.iter().map(|v| v[j]).sum::<f64>() / window.len() as f64)
            .collect()
    })
}
