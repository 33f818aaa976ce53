//! Seeing what the assistant does: recorded flights of `trainer eval --record` read back, and
//! the live view of `trainer train --live` through a Foxglove WebSocket client.

mod support;

use envsim::env::{EnvState, StepInfo};
use envsim::math::UavPose;
use envsim::obs::{AssistantAction, Observation};
use envsim::validation::{Episode, Protocol, Watcher};
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::sync::Mutex;
use support::*;
use trainer::viz::topics;

/// Every message of an MCAP file: topic, schema name and encoding, log time, payload.
struct Message {
    topic: String,
    schema: String,
    encoding: String,
    log_time: u64,
    data: Vec<u8>,
}

fn read_mcap(path: &Path) -> Vec<Message> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            let schema = m.channel.schema.as_ref().unwrap();
            Message {
                topic: m.channel.topic.clone(),
                schema: schema.name.clone(),
                encoding: schema.encoding.clone(),
                log_time: m.log_time,
                data: m.data.to_vec(),
            }
        })
        .collect()
}

/// The figures of an eval's `--json` line without what differs between two runs of the same
/// evaluation: output paths and wall times.
fn figures(mut j: serde_json::Value) -> serde_json::Value {
    let o = j.as_object_mut().unwrap();
    for k in [
        "out",
        "recordings",
        "seconds",
        "assisted_seconds",
        "unassisted_seconds",
    ] {
        o.remove(k);
    }
    j
}

/// The final pose of each episode a watcher watches.
struct FinalPoses {
    episode: Episode,
    last: Mutex<Option<(UavPose, u32)>>,
}

impl Watcher for FinalPoses {
    fn watches(&self, e: &Episode) -> bool {
        *e == self.episode
    }
    fn begin(&self, _: &Episode, _: &EnvState, _: &Observation) {}
    fn step(
        &self,
        _: &Episode,
        env: &EnvState,
        obs: &Observation,
        _: &StepInfo,
        _: Option<&AssistantAction>,
        ended: bool,
    ) {
        if ended {
            *self.last.lock().unwrap() = Some((obs.pose, env.step));
        }
    }
}

/// `trainer eval --record` on the committed assistant: the figures are those without
/// `--record`; per recorded episode two MCAPs (assisted, alone), a PNG and a GIF; a recording
/// has the documented topics and schemas, one message per step on each per-step topic, and the
/// UAV's transform at its last step is the flight's final pose, flown again here in-process.
#[test]
fn recorded_flights_read_back_and_change_no_figure() {
    let dir = scratch("record");
    let assistant = root().join("assets/assistant");
    let eval = |out: &str, record: bool| {
        let mut args = vec![
            "eval".to_string(),
            assistant.display().to_string(),
            "--beta-step".into(),
            "0.5".into(),
            "--out".into(),
            dir.join(out).display().to_string(),
            "--json".into(),
        ];
        if record {
            args.extend(["--record".into(), "1".into()]);
        }
        run_ok(&args)
    };
    let recorded = eval("recorded", true);
    let plain = eval("plain", false);
    assert_eq!(
        figures(recorded.clone()),
        figures(plain),
        "--record changed a figure"
    );

    let rec = dir.join("recorded/recordings");
    let mut names: Vec<String> = std::fs::read_dir(&rec)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut want = Vec::new();
    for beta in ["0.00", "0.50", "1.00"] {
        let stem = format!("beta-{beta}-mission-0");
        want.extend([
            format!("{stem}-alone.mcap"),
            format!("{stem}-assisted.gif"),
            format!("{stem}-assisted.mcap"),
            format!("{stem}.png"),
        ]);
    }
    want.sort();
    assert_eq!(names, want);
    let listed = recorded["recordings"].as_array().unwrap();
    assert_eq!(listed.len(), want.len(), "{recorded}");
    let gif = std::fs::metadata(rec.join("beta-0.50-mission-0-assisted.gif")).unwrap();
    assert!(gif.len() < 5_000_000, "GIF of {} bytes", gif.len());
    assert!(
        std::fs::read(rec.join("beta-0.50-mission-0.png")).unwrap()[..8] == *b"\x89PNG\r\n\x1a\n"
    );

    // The same episode flown again in this process, with the same assistant.
    let episode = Episode {
        beta_index: 1,
        beta: 0.5,
        mission: 0,
        pilot_seed: 0,
    };
    let target =
        trainer::assistant::resolve_target(Some(&assistant), true, "policy", None, None, &[])
            .unwrap();
    let mut policy = target.assistants(&target.env, 1).unwrap().unwrap();
    let watcher = FinalPoses {
        episode,
        last: Mutex::new(None),
    };
    let protocol = Protocol::paper(vec![0.0, 0.5, 1.0]);
    let rec_watcher = &watcher as &dyn Watcher;
    let assistants = policy
        .iter_mut()
        .map(|p| Some(p as &mut (dyn envsim::validation::Assistant + Send)))
        .collect();
    envsim::validation::run_watched(
        &target.env,
        &protocol,
        assistants,
        Some(rec_watcher),
        &|_, _| {},
    )
    .unwrap();
    let (final_pose, steps) = watcher.last.lock().unwrap().unwrap();

    let messages = read_mcap(&rec.join("beta-0.50-mission-0-assisted.mcap"));
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    let mut schemas: BTreeMap<&str, (&str, &str)> = BTreeMap::new();
    for m in &messages {
        *counts.entry(&m.topic).or_default() += 1;
        schemas.insert(&m.topic, (&m.schema, &m.encoding));
    }
    let want_schemas: BTreeMap<&str, (&str, &str)> = [
        (topics::SCENE_TOPIC, ("foxglove.SceneUpdate", "protobuf")),
        (topics::TF_TOPIC, ("foxglove.FrameTransforms", "protobuf")),
        (topics::GREY_TOPIC, ("foxglove.RawImage", "protobuf")),
        (topics::DEPTH_TOPIC, ("foxglove.RawImage", "protobuf")),
        (topics::LATENT_TOPIC, (topics::LATENT_TOPIC, "jsonschema")),
        (topics::PLOTS_TOPIC, (topics::PLOTS_TOPIC, "jsonschema")),
        (topics::EVENTS_TOPIC, ("foxglove.Log", "protobuf")),
    ]
    .into_iter()
    .collect();
    assert_eq!(schemas, want_schemas);
    // One message per step and the start on every per-step topic.
    let frames = steps as usize + 1;
    for t in &topics::TOPICS[..6] {
        assert_eq!(counts[t], frames, "{t}: {counts:?}");
    }
    // Events: the first task at the start, the episode's end last.
    let events: Vec<&Message> = messages
        .iter()
        .filter(|m| m.topic == topics::EVENTS_TOPIC)
        .collect();
    let text = |m: &Message| String::from_utf8_lossy(&m.data).into_owned();
    assert!(text(events[0]).contains("task 1 of"), "{}", text(events[0]));
    assert!(text(events[events.len() - 1]).contains("episode over after"));
    // The plots of the last step agree with the flight.
    let last_plot = messages
        .iter()
        .rfind(|m| m.topic == topics::PLOTS_TOPIC)
        .unwrap();
    let plot: serde_json::Value = serde_json::from_slice(&last_plot.data).unwrap();
    assert_eq!(plot["step"], steps);
    assert!(
        plot["assistant"].is_object() && plot["costs"].is_object(),
        "{plot}"
    );

    // The pilot alone's recording: the same topics but the latent (no assistant).
    let alone = read_mcap(&rec.join("beta-0.50-mission-0-alone.mcap"));
    let alone_topics: std::collections::BTreeSet<&str> =
        alone.iter().map(|m| m.topic.as_str()).collect();
    let want_alone: std::collections::BTreeSet<&str> = topics::TOPICS
        .into_iter()
        .filter(|t| *t != topics::LATENT_TOPIC)
        .collect();
    assert_eq!(alone_topics, want_alone);

    // The last transform world -> uav is the final pose (protobuf read by hand: translation
    // and rotation of the first FrameTransform).
    let last_tf = messages
        .iter()
        .rfind(|m| m.topic == topics::TF_TOPIC)
        .unwrap();
    assert_eq!(last_tf.log_time, u64::from(steps) * 200_000_000);
    let (t, q) = first_transform(&last_tf.data);
    let p = final_pose.position;
    assert_eq!(t, [f64::from(p.x), f64::from(p.y), f64::from(p.z)]);
    let yaw = 2.0 * q[2].atan2(q[3]);
    assert!(
        (yaw - f64::from(final_pose.yaw)).abs() < 1e-6,
        "{yaw} vs {}",
        final_pose.yaw
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A protobuf varint at `at`.
fn varint(b: &[u8], at: &mut usize) -> u64 {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let byte = b[*at];
        *at += 1;
        v |= u64::from(byte & 0x7f) << shift;
        if byte & 0x80 == 0 {
            break;
        }
    }
    v
}

/// The fields of a protobuf message: (field number, wire type, bytes of a length-delimited
/// field or of a fixed64).
fn fields(b: &[u8]) -> Vec<(u64, u64, &[u8])> {
    let mut at = 0;
    let mut out = Vec::new();
    while at < b.len() {
        let key = varint(b, &mut at);
        let (field, wire) = (key >> 3, key & 7);
        match wire {
            0 => {
                varint(b, &mut at);
            }
            1 => {
                out.push((field, wire, &b[at..at + 8]));
                at += 8;
            }
            2 => {
                let n = varint(b, &mut at) as usize;
                out.push((field, wire, &b[at..at + n]));
                at += n;
            }
            5 => at += 4,
            w => panic!("wire type {w}"),
        }
    }
    out
}

/// `x, y, z` (or `x, y, z, w`) doubles of a Vector3 or Quaternion message (absent fields 0).
fn doubles<const N: usize>(b: &[u8]) -> [f64; N] {
    let mut v = [0.0; N];
    for (f, _, bytes) in fields(b) {
        v[f as usize - 1] = f64::from_le_bytes(bytes.try_into().unwrap());
    }
    v
}

/// Translation and rotation of the first transform of a FrameTransforms message
/// (FrameTransforms.transforms = 1; FrameTransform.translation = 4, rotation = 5).
fn first_transform(b: &[u8]) -> ([f64; 3], [f64; 4]) {
    let (_, _, first) = fields(b).into_iter().find(|f| f.0 == 1).unwrap();
    let tf = fields(first);
    let get = |n| tf.iter().find(|f| f.0 == n).map(|f| f.2).unwrap_or(&[]);
    (doubles::<3>(get(4)), doubles::<4>(get(5)))
}

/// A minimal WebSocket client (RFC 6455) on loopback: the upgrade with Foxglove's
/// subprotocol, masked text frames out, unmasked frames in.
struct Client {
    stream: TcpStream,
}

impl Client {
    fn connect(port: u16) -> Self {
        let mut stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
        stream
            .set_read_timeout(Some(std::time::Duration::from_secs(120)))
            .unwrap();
        write!(
            stream,
            "GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
             Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
             Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
        )
        .unwrap();
        let mut head = Vec::new();
        let mut byte = [0u8];
        while !head.ends_with(b"\r\n\r\n") {
            stream.read_exact(&mut byte).unwrap();
            head.push(byte[0]);
        }
        let head = String::from_utf8_lossy(&head).to_lowercase();
        assert!(head.starts_with("http/1.1 101"), "{head}");
        assert!(
            head.contains("sec-websocket-protocol: foxglove.sdk.v1"),
            "{head}"
        );
        Self { stream }
    }

    /// The next data frame: (opcode, payload); pings are skipped.
    fn read(&mut self) -> (u8, Vec<u8>) {
        loop {
            let mut h = [0u8; 2];
            self.stream.read_exact(&mut h).unwrap();
            let opcode = h[0] & 0x0f;
            assert_eq!(h[1] & 0x80, 0, "server frames are unmasked");
            let len = match h[1] & 0x7f {
                126 => {
                    let mut b = [0u8; 2];
                    self.stream.read_exact(&mut b).unwrap();
                    u64::from(u16::from_be_bytes(b))
                }
                127 => {
                    let mut b = [0u8; 8];
                    self.stream.read_exact(&mut b).unwrap();
                    u64::from_be_bytes(b)
                }
                n => u64::from(n),
            };
            let mut payload = vec![0u8; len as usize];
            self.stream.read_exact(&mut payload).unwrap();
            assert_ne!(h[0] & 0x80, 0, "unfragmented frames");
            if opcode != 9 && opcode != 10 {
                return (opcode, payload);
            }
        }
    }

    fn send_text(&mut self, text: &str) {
        let key = [0x12u8, 0x34, 0x56, 0x78];
        let bytes = text.as_bytes();
        let mut frame = vec![0x81u8];
        match bytes.len() {
            n if n < 126 => frame.push(0x80 | n as u8),
            n => {
                frame.push(0x80 | 126);
                frame.extend_from_slice(&(n as u16).to_be_bytes());
            }
        }
        frame.extend_from_slice(&key);
        frame.extend(bytes.iter().enumerate().map(|(i, b)| b ^ key[i % 4]));
        self.stream.write_all(&frame).unwrap();
    }
}

/// `trainer train --live` on the smoke config: a Foxglove WebSocket client on loopback gets
/// `serverInfo` and the advertised topics, subscribes to the plots, receives message-data
/// frames, and disconnects; the run finishes with the parameters of the same run without
/// `--live`.
#[test]
#[ignore]
fn a_live_client_comes_and_goes_and_nothing_trained_changes() {
    let dir = scratch("live");
    let args = |name: &str, live: bool| {
        let mut a: Vec<String> = [
            "train",
            "--config",
            "configs/smoke.toml",
            "--set",
            "run.epochs=6",
            "--run-dir",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        a.push(dir.join(name).display().to_string());
        if live {
            a.extend(["--live".into(), "127.0.0.1:0".into()]);
        }
        a.push("--json".into());
        a
    };
    let mut live = Watched::spawn(&args("live", true));
    live.wait_for_line("live view of env");
    let port: u16 = {
        let text = live.stderr_text();
        let at = text.find("ws://127.0.0.1:").unwrap() + "ws://127.0.0.1:".len();
        text[at..]
            .chars()
            .take_while(char::is_ascii_digit)
            .collect::<String>()
            .parse()
            .unwrap()
    };
    let mut client = Client::connect(port);
    let mut plots = None;
    let mut server_info = false;
    while plots.is_none() {
        let (opcode, payload) = client.read();
        assert_eq!(opcode, 1, "JSON text frames before any subscription");
        let j: serde_json::Value = serde_json::from_slice(&payload).unwrap();
        match j["op"].as_str() {
            Some("serverInfo") => server_info = true,
            Some("advertise") => {
                let channels = j["channels"].as_array().unwrap();
                let names: Vec<&str> = channels
                    .iter()
                    .map(|c| c["topic"].as_str().unwrap())
                    .collect();
                for t in topics::TOPICS {
                    assert!(names.contains(&t), "{t} not advertised: {names:?}");
                }
                plots = channels
                    .iter()
                    .find(|c| c["topic"] == topics::PLOTS_TOPIC)
                    .map(|c| c["id"].as_u64().unwrap());
            }
            _ => {}
        }
    }
    assert!(server_info, "serverInfo comes first");
    client.send_text(&format!(
        r#"{{"op":"subscribe","subscriptions":[{{"id":1,"channelId":{}}}]}}"#,
        plots.unwrap()
    ));
    let mut received = 0;
    while received < 3 {
        let (opcode, payload) = client.read();
        if opcode == 2 {
            // Message data: opcode 1, subscription id, log time, the JSON plots.
            assert_eq!(payload[0], 1);
            assert_eq!(u32::from_le_bytes(payload[1..5].try_into().unwrap()), 1);
            let plot: serde_json::Value = serde_json::from_slice(&payload[13..]).unwrap();
            assert!(plot["blend"].is_object(), "{plot}");
            received += 1;
        }
    }
    drop(client);
    let out = live.finish();
    assert!(out.status.success(), "{}", stderr(&out));
    let with_live = last_json(&out);
    let without = run_ok(&args("plain", false));
    assert_eq!(with_live["status"], "finished", "{with_live}");
    assert_eq!(with_live["parameters_crc32"], without["parameters_crc32"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The committed Foxglove layout names only topics that recordings have, and every message
/// path of its plots exists in the messages.
#[test]
fn the_layout_shows_only_what_recordings_hold() {
    let text = std::fs::read_to_string(root().join("docs/foxglove/layout.json")).unwrap();
    let layout: serde_json::Value = serde_json::from_str(&text).unwrap();
    fn strings<'a>(v: &'a serde_json::Value, out: &mut Vec<&'a str>) {
        match v {
            serde_json::Value::String(s) => out.push(s),
            serde_json::Value::Array(a) => a.iter().for_each(|x| strings(x, out)),
            serde_json::Value::Object(o) => {
                // Topics are keys of the 3D panel's settings.
                out.extend(o.keys().map(String::as_str));
                o.values().for_each(|x| strings(x, out));
            }
            _ => {}
        }
    }
    let mut all = Vec::new();
    strings(&layout["configById"], &mut all);
    let plots = serde_json::to_value(trainer::viz::frame::Frame::example().plots()).unwrap();
    let latent = serde_json::json!({"step": 0, "latent": vec![0.0; envsim::obs::LATENT_DIM]});
    let mut shown = BTreeMap::new();
    for s in all.into_iter().filter(|s| s.starts_with('/')) {
        let (topic, path) = s.split_once('.').unwrap_or((s, ""));
        assert!(topics::TOPICS.contains(&topic), "{s}: no such topic");
        *shown.entry(topic).or_insert(0) += 1;
        let mut at = match topic {
            topics::PLOTS_TOPIC => &plots,
            topics::LATENT_TOPIC => &latent,
            _ => {
                assert!(path.is_empty(), "{s}");
                continue;
            }
        };
        for part in path.split('.') {
            let (name, index) = match part.split_once('[') {
                Some((n, i)) => (n, Some(i.trim_end_matches(']').parse::<usize>().unwrap())),
                None => (part, None),
            };
            at = at
                .get(name)
                .unwrap_or_else(|| panic!("{s}: no field {name}"));
            if let Some(i) = index {
                at = at.get(i).unwrap_or_else(|| panic!("{s}: no element {i}"));
            }
        }
    }
    for t in topics::TOPICS {
        if t != topics::TF_TOPIC {
            assert!(shown.contains_key(t), "the layout does not show {t}");
        }
    }
}

/// `--live` on an address in use is bad input (exit 2, naming the address) and leaves no run
/// directory behind.
#[test]
fn a_live_address_in_use_exits_2_before_the_run_starts() {
    let dir = scratch("live-busy");
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = busy.local_addr().unwrap().to_string();
    let out = trainer(&[
        "train",
        "--config",
        "configs/smoke.toml",
        "--run-dir",
        dir.to_str().unwrap(),
        "--live",
        &addr,
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains(&format!("--live {addr}")),
        "{}",
        stderr(&out)
    );
    assert!(!dir.exists(), "a run directory was left behind");
}
