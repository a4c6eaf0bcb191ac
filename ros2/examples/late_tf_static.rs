//! A late-joining `/tf_static` subscriber (reliable, transient local, keep last 1, as
//! tf2's static listener subscribes), for the ROS 2 test: there is no `tf2_msgs` wheel
//! on PyPI, so rclpy cannot decode the message; this decodes it with the same DDS stack.
//!
//! ```sh
//! ROS_DOMAIN_ID=N cargo run -p viwo-ros2 --example late_tf_static -- [TOPIC] [SECONDS]
//! ```
//!
//! Prints one line per transform of the first message it is given, `parent child tx ty
//! tz qx qy qz qw stamp_ns`, and exits 0; exits 1 when nothing came within SECONDS (5).

use std::process::ExitCode;
use std::time::Duration;

use ros2_client::{
    Context, ContextOptions, MessageTypeName, NodeName, NodeOptions, QosProfile,
    qos::{Durability, History, WhenFull},
};
use serde::Deserialize;
use viwo_core::time::{Clock, MonotonicClock};
use viwo_ros2::{Ros2Settings, topic_name};

#[derive(Debug, Deserialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

#[derive(Debug, Deserialize)]
struct Header {
    stamp: Time,
    frame_id: String,
}

#[derive(Debug, Deserialize)]
struct Vector3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Debug, Deserialize)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Debug, Deserialize)]
struct Transform {
    translation: Vector3,
    rotation: Quaternion,
}

#[derive(Debug, Deserialize)]
struct TransformStamped {
    header: Header,
    child_frame_id: String,
    transform: Transform,
}

/// `tf2_msgs/TFMessage`.
#[derive(Debug, Deserialize)]
struct TfMessage {
    transforms: Vec<TransformStamped>,
}

fn main() -> ExitCode {
    let mut args = std::env::args().skip(1);
    let topic = args.next().unwrap_or_else(|| "/tf_static".into());
    let seconds: f64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(5.0);
    match listen(&topic, Duration::from_secs_f64(seconds)) {
        Ok(Some(m)) => {
            for t in &m.transforms {
                let (v, q) = (&t.transform.translation, &t.transform.rotation);
                let stamp = i64::from(t.header.stamp.sec) * 1_000_000_000
                    + i64::from(t.header.stamp.nanosec);
                println!(
                    "{} {} {} {} {} {} {} {} {} {stamp}",
                    t.header.frame_id, t.child_frame_id, v.x, v.y, v.z, q.x, q.y, q.z, q.w
                );
            }
            ExitCode::SUCCESS
        }
        Ok(None) => {
            eprintln!("late_tf_static: nothing on {topic} within {seconds} s");
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("late_tf_static: {e}");
            ExitCode::FAILURE
        }
    }
}

fn listen(topic: &str, timeout: Duration) -> Result<Option<TfMessage>, String> {
    let domain = Ros2Settings::default().domain();
    let ctx = Context::with_options(ContextOptions::new().domain_id(domain))
        .map_err(|e| format!("DDS participant: {e:?}"))?;
    let name = NodeName::new("/", "viwo_late_tf_static").map_err(|e| format!("{e:?}"))?;
    let mut node = ctx
        .new_node(name, NodeOptions::new().enable_rosout(false))
        .map_err(|e| format!("node: {e:?}"))?;
    let qos = QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Wait(Duration::from_millis(5)))
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 1 });
    let t = node
        .create_topic(
            &topic_name("/", topic)?,
            MessageTypeName::new("tf2_msgs", "TFMessage"),
            &qos,
        )
        .map_err(|e| format!("topic {topic}: {e:?}"))?;
    let sub = node
        .create_subscription::<TfMessage>(&t, Some(qos))
        .map_err(|e| format!("subscription {topic}: {e:?}"))?;
    let clock = MonotonicClock::new();
    let end = clock.now_ns().saturating_add(timeout.as_nanos() as u64);
    while clock.now_ns() < end {
        match sub.take() {
            Ok(Some((m, _))) => return Ok(Some(m)),
            Ok(None) => std::thread::sleep(Duration::from_millis(10)),
            Err(e) => return Err(format!("reading {topic}: {e:?}")),
        }
    }
    Ok(None)
}
