//! The topic table: one line per topic. From it come the `Topic` constants, [`TOPICS`],
//! each message type's [`Message`] impl, and the name → type dispatch the tools use
//! ([`with_topic`], [`for_each_topic`]): a new topic is one line here plus its struct in
//! `messages.rs`, and `viwo topics|echo|hz` and the field log know it.

use std::fmt::Debug;

use iceoryx2::prelude::ZeroCopySend;

use crate::MAX_SUBSCRIBERS;
use crate::messages::*;

/// Static description of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topic {
    /// Short name as used by the CLI (`imu`, `wheel`, ...); the service is `<ns>/<name>`.
    pub name: &'static str,
    /// The iceoryx2 type name of its payload.
    pub type_name: &'static str,
    /// One line for `viwo topics`.
    pub description: &'static str,
    /// Samples each subscriber can queue before the oldest is overwritten.
    pub buffer: usize,
    /// Samples a late subscriber receives on connecting.
    pub history: usize,
    /// Most subscribers at once. Every subscriber's queue is shared memory the publisher
    /// reserves up front, so large payloads (camera frames) allow few.
    pub max_subscribers: usize,
}

/// A message type with its topic. Small messages are also `Copy` and are published and
/// received by value; large ones (camera frames) are written in place with
/// [`Publisher::publish_in_place`](crate::Publisher::publish_in_place) and read in place
/// with [`Subscriber::recv_sample`](crate::Subscriber::recv_sample).
pub trait Message: ZeroCopySend + Debug + serde::Serialize + Send + 'static {
    /// The topic this type is published on.
    const TOPIC: Topic;

    /// The publisher's sequence number, for types that carry one (gaps = lost samples).
    fn seq(&self) -> Option<u64> {
        None
    }

    /// The host time (CLOCK_MONOTONIC, ns) the message stands for: when its sample was
    /// taken, its frame exposed, its pose valid. Receive time minus this is the message's
    /// delay (`viwo delay`). `None` for topics without one (latched tables).
    fn stamp_ns(&self) -> Option<u64> {
        None
    }

    /// Whether [`Message::stamp_ns`] gives a stamp.
    const STAMPED: bool = false;
}

/// Something to do with the message type of one topic ([`with_topic`]).
pub trait TopicFn {
    /// What it returns.
    type Output;
    /// Does it for message type `T` (its topic is `T::TOPIC`).
    fn call<T: Message>(self) -> Self::Output;
}

/// Something to do for every topic's message type ([`for_each_topic`]).
pub trait TopicVisitor {
    /// Visits message type `T` (its topic is `T::TOPIC`).
    fn visit<T: Message>(&mut self);
}

/// Transforms travel on two topics with one type; these wrappers pick the topic.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[repr(C)]
#[type_name("viwo::TransformMsg")]
pub struct StaticTransform(pub TransformMsg);
/// A time-stamped transform on the `tf` topic.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[repr(C)]
#[type_name("viwo::TransformMsg")]
pub struct DynamicTransform(pub TransformMsg);

macro_rules! topics {
    ($(
        $konst:ident: $ty:ty = $name:literal $type_name:literal, buffer $buffer:expr,
        history $history:expr, subscribers $subs:expr
        $(, stamp $m:ident => $stamp:expr)? $(, seq = $seq:ident)?, $desc:literal;
    )*) => {
        $(
            #[doc = concat!("`", $name, "`: ", $desc, ".")]
            pub const $konst: Topic = Topic {
                name: $name,
                type_name: $type_name,
                description: $desc,
                buffer: $buffer,
                history: $history,
                max_subscribers: $subs,
            };
            impl Message for $ty {
                const TOPIC: Topic = $konst;
                $(fn seq(&self) -> Option<u64> {
                    Some(self.$seq)
                })?
                $(
                    const STAMPED: bool = true;
                    fn stamp_ns(&self) -> Option<u64> {
                        let $m = self;
                        Some($stamp)
                    }
                )?
            }
        )*

        /// Every topic viwo knows, in table order.
        pub const TOPICS: &[Topic] = &[$($konst),*];

        /// `f.call::<T>()` for the message type `T` of topic `name`; `None` when `name`
        /// is not a topic.
        pub fn with_topic<F: TopicFn>(name: &str, f: F) -> Option<F::Output> {
            match name {
                $($name => Some(f.call::<$ty>()),)*
                _ => None,
            }
        }

        /// `f.visit::<T>()` for every topic's message type, in table order.
        pub fn for_each_topic<F: TopicVisitor>(f: &mut F) {
            $(f.visit::<$ty>();)*
        }
    };
}

// name, iceoryx2 type name, per-subscriber buffer, history for late subscribers, most
// subscribers, the host-time stamp (if any), the sequence-number field (if any),
// description.
#[rustfmt::skip]
topics! {
    IMU: ImuSample = "imu" "viwo::ImuSample", buffer 400, history 0, subscribers MAX_SUBSCRIBERS, stamp m => m.t_host_ns, seq = seq, "Hi226 samples in SI units (200 Hz)";
    WHEEL: WheelSample = "wheel" "viwo::WheelSample", buffer 200, history 0, subscribers MAX_SUBSCRIBERS, stamp m => m.t_host_ns, seq = seq, "STM32 encoder samples, unwrapped ticks (100 Hz)";
    HEALTH: DeviceHealth = "health" "viwo::DeviceHealth", buffer 64, history 8, subscribers MAX_SUBSCRIBERS, stamp m => m.t_host_ns, "per-device link state, rates and error counters (1 Hz + changes)";
    SIM_TRUTH: SimTruth = "sim/truth" "viwo::SimTruth", buffer 600, history 0, subscribers MAX_SUBSCRIBERS, "simulator ground truth per sample: true sample time and robot state";
    TF_STATIC: StaticTransform = "tf_static" "viwo::TransformMsg", buffer 64, history 64, subscribers MAX_SUBSCRIBERS, "static transforms (sensor mounts), latched for late subscribers";
    TF: DynamicTransform = "tf" "viwo::TransformMsg", buffer 400, history 0, subscribers MAX_SUBSCRIBERS, stamp m => m.0.t_ns, "time-stamped transforms (map→odom, odom→base_link)";
    CAMERA: RgbdFrame = "camera" "viwo::RgbdFrame", buffer 2, history 0, subscribers 4, stamp m => m.t_host_ns, seq = seq, "RGB-D frames, color RGB8 + depth Z16 aligned to color (30 Hz)";
    CAMERA_INFO: CameraInfo = "camera_info" "viwo::CameraInfo", buffer 4, history 1, subscribers MAX_SUBSCRIBERS, "camera intrinsics and depth scale (latched)";
    THREADS: ThreadHealth = "threads" "viwo::ThreadHealth", buffer 64, history 16, subscribers MAX_SUBSCRIBERS, stamp m => m.t_host_ns, "per-thread liveness of viwod (1 Hz from each processing loop)";
    SYSTEM: SystemHealth = "system" "viwo::SystemHealth", buffer 16, history 1, subscribers MAX_SUBSCRIBERS, stamp m => m.t_host_ns, "viwod summary: threads alive, devices streaming, status line (1 Hz)";
    WHEEL_CMD: WheelCommandMsg = "wheel_cmd" "viwo::WheelCommandMsg", buffer 16, history 0, subscribers MAX_SUBSCRIBERS, stamp m => m.t_host_ns, "wheel speed commands for the STM32 (forwarded once, TTL at the MCU)";
    WHEEL_CMD_FATE: WheelCommandFate = "wheel_cmd_fate" "viwo::WheelCommandFate", buffer 64, history 0, subscribers MAX_SUBSCRIBERS, stamp m => m.t_host_ns, "what became of each wheel command: forwarded (as sent, limits applied) or why refused";
    ODOM: Odometry = "odom_combined" "viwo::Odometry", buffer 400, history 1, subscribers MAX_SUBSCRIBERS, stamp m => m.t_host_ns, seq = seq, "VIWO filter output: base_link in odom, twist, covariance (IMU rate)";
    VISUAL_POSE: VisualPoseMsg = "visual_pose" "viwo::VisualPoseMsg", buffer 64, history 0, subscribers MAX_SUBSCRIBERS, stamp m => m.t_host_ns, "SLAM poses at image time for the filter";
    FUSION_HEALTH: FusionHealth = "fusion_health" "viwo::FusionHealth", buffer 16, history 1, subscribers MAX_SUBSCRIBERS, stamp m => m.t_host_ns, "filter counts, calibration and bias estimates with σ, slip (1 Hz)";
    SLAM_STATUS: SlamStatus = "slam_status" "viwo::SlamStatus", buffer 16, history 1, subscribers MAX_SUBSCRIBERS, stamp m => m.t_host_ns, "SLAM counts (frames, keyframes, loops) and frame-path time (1 Hz)";
    MAP: MapGrid = "map" "viwo::MapGrid", buffer 1, history 1, subscribers 4, stamp m => m.t_host_ns, seq = seq, "SLAM occupancy grid in the map frame (≤ 1 Hz when the map changed; latched)";
    CLOUD: MapCloud = "cloud" "viwo::MapCloud", buffer 1, history 1, subscribers 4, stamp m => m.t_host_ns, seq = seq, "SLAM point cloud in the map frame, voxel-downsampled (with each map; latched)";
    VIEW_HEALTH: ViewHealth = "view" "viwo::ViewHealth", buffer 16, history 1, subscribers MAX_SUBSCRIBERS, stamp m => m.t_host_ns, "live view: clients, and what the server queued and dropped for each (1 Hz while --view runs)";
}

/// Looks a topic up by its short name.
pub fn topic_by_name(name: &str) -> Option<&'static Topic> {
    TOPICS.iter().find(|t| t.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Collects what the table generated, per topic.
    #[derive(Default)]
    struct Seen(Vec<(Topic, &'static str)>);

    impl TopicVisitor for Seen {
        fn visit<T: Message>(&mut self) {
            // SAFETY: `type_name` only returns the name the derive was given.
            self.0
                .push((T::TOPIC, unsafe { <T as ZeroCopySend>::type_name() }));
        }
    }

    struct Name;

    impl TopicFn for Name {
        type Output = &'static str;
        fn call<T: Message>(self) -> &'static str {
            T::TOPIC.name
        }
    }

    #[test]
    fn the_table_is_consistent_with_the_types_and_the_dispatch() {
        let mut seen = Seen::default();
        for_each_topic(&mut seen);
        assert_eq!(seen.0.len(), TOPICS.len());
        for ((topic, type_name), listed) in seen.0.iter().zip(TOPICS) {
            assert_eq!(topic, listed);
            assert_eq!(
                topic.type_name, *type_name,
                "{}: the struct's #[type_name]",
                topic.name
            );
            assert_eq!(with_topic(topic.name, Name), Some(topic.name));
            assert!(
                topic.buffer >= 1 && topic.max_subscribers >= 1,
                "{}",
                topic.name
            );
        }
        let mut names: Vec<_> = TOPICS.iter().map(|t| t.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), TOPICS.len(), "topic names are unique");
        assert_eq!(with_topic("no_such_topic", Name), None);
        assert_eq!(
            ImuSample {
                seq: 7,
                ..Default::default()
            }
            .seq(),
            Some(7)
        );
        assert_eq!(CameraInfo::default().seq(), None);
    }
}
