//! Performance checks shared by `cairn-sim bench`, `cairn-sim bench-rates` and the criterion
//! bench: a lockstep survey mission with every telemetry frame serialised, and a real-time
//! telemetry-rate measurement over real sockets.

#![allow(deprecated)]

use std::collections::HashMap;
use std::net::UdpSocket;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::*;
use mavlink::{MavHeader, Message};
use serde::Serialize;

use crate::codec::{FrameDecoder, encode_v2};
use crate::config::{Flavour, SimConfig};
use crate::swarm::Swarm;
use crate::{SimError, runner};

const GCS: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};

/// CPU time consumed by the calling thread (Linux `/proc/thread-self/schedstat`), if known.
pub fn thread_cpu_time() -> Option<Duration> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: u64 = s.split_whitespace().next()?.parse().ok()?;
    Some(Duration::from_nanos(ns))
}

/// Result of [`lockstep_mission`].
#[derive(Debug, Clone, Serialize)]
pub struct LockstepReport {
    pub vehicles: usize,
    pub physics_hz: f64,
    pub simulated_s: f64,
    /// Wall-clock seconds of the run.
    pub wall_s: f64,
    /// CPU seconds of the (single-threaded) run; equals `wall_s` where unmeasurable.
    pub cpu_s: f64,
    /// Simulated seconds per CPU second.
    pub realtime_factor: f64,
    pub frames_encoded: u64,
    pub bytes_encoded: u64,
    pub waypoints_reached: u64,
}

fn command(sw: &mut Swarm, i: usize, command: MavCmd, p: [f32; 7], sink: &mut Sink) {
    let sys = sw.vehicle(i).map(|v| v.system_id()).unwrap_or(1);
    let m = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: sys,
        target_component: 1,
        confirmation: 0,
    });
    sw.handle_mavlink(i, GCS, &m);
    sink.drain(sw, i);
}

/// Encodes everything the vehicles emit, as the socket shell would.
#[derive(Default)]
struct Sink {
    buf: Vec<u8>,
    frames: u64,
    bytes: u64,
    reached: u64,
    seq: u8,
    last_requested: Option<u16>,
}

impl Sink {
    fn drain(&mut self, sw: &mut Swarm, i: usize) {
        let Some(v) = sw.vehicle_mut(i) else { return };
        while let Some(m) = v.poll_transmit() {
            self.buf.clear();
            self.seq = self.seq.wrapping_add(1);
            self.bytes += encode_v2(&mut self.buf, v.header(self.seq), &m) as u64;
            self.frames += 1;
            match m {
                MavMessage::MISSION_ITEM_REACHED(_) => self.reached += 1,
                MavMessage::MISSION_REQUEST_INT(r) => self.last_requested = Some(r.seq),
                _ => {}
            }
        }
    }
}

/// A lawnmower survey (legs `leg_m` long, `spacing_m` apart) repeated forever by DO_JUMP,
/// as MISSION_ITEM_INTs for vehicle `i`.
fn survey(
    sw: &Swarm,
    i: usize,
    legs: usize,
    leg_m: f64,
    spacing_m: f64,
) -> Vec<MISSION_ITEM_INT_DATA> {
    let Some(t) = sw.truth(i) else {
        return Vec::new();
    };
    let home = t.home.latlon();
    let mut items = Vec::new();
    let sys = t.system_id;
    let first = if t.flavour == Flavour::ArduPilot {
        1
    } else {
        0
    };
    let mk = |seq: u16, cmd: MavCmd, lat: f64, lon: f64, z: f32, p1: f32, p2: f32| {
        MISSION_ITEM_INT_DATA {
            seq,
            command: cmd,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            x: (lat * 1e7).round() as i32,
            y: (lon * 1e7).round() as i32,
            z,
            param1: p1,
            param2: p2,
            autocontinue: 1,
            target_system: sys,
            target_component: 1,
            ..Default::default()
        }
    };
    if first == 1 {
        items.push(mk(
            0,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            home.lat,
            home.lon,
            0.0,
            0.0,
            0.0,
        ));
    }
    items.push(mk(
        items.len() as u16,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        0.0,
        0.0,
        30.0,
        0.0,
        0.0,
    ));
    items.push(mk(
        items.len() as u16,
        MavCmd::MAV_CMD_DO_CHANGE_SPEED,
        0.0,
        0.0,
        0.0,
        1.0,
        8.0,
    ));
    let loop_start = items.len() as u16;
    for k in 0..legs {
        let e = k as f64 * spacing_m;
        let (n0, n1) = if k % 2 == 0 {
            (0.0, leg_m)
        } else {
            (leg_m, 0.0)
        };
        for n in [n0, n1] {
            let p = home.destination(e.atan2(n).to_degrees(), e.hypot(n));
            items.push(mk(
                items.len() as u16,
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                p.lat,
                p.lon,
                30.0,
                0.0,
                0.0,
            ));
        }
    }
    items.push(mk(
        items.len() as u16,
        MavCmd::MAV_CMD_DO_JUMP,
        0.0,
        0.0,
        0.0,
        f32::from(loop_start),
        -1.0,
    ));
    items
}

fn upload(
    sw: &mut Swarm,
    i: usize,
    items: &[MISSION_ITEM_INT_DATA],
    sink: &mut Sink,
) -> Result<(), SimError> {
    let sys = sw.vehicle(i).map(|v| v.system_id()).unwrap_or(1);
    sw.handle_mavlink(
        i,
        GCS,
        &MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: sys,
            target_component: 1,
        }),
    );
    for _ in 0..items.len() {
        sink.last_requested = None;
        sink.drain(sw, i);
        let Some(seq) = sink.last_requested else {
            break;
        };
        let item = items
            .get(usize::from(seq))
            .ok_or_else(|| SimError::Config("upload asked for a missing item".into()))?;
        sw.handle_mavlink(i, GCS, &MavMessage::MISSION_ITEM_INT(item.clone()));
    }
    sink.drain(sw, i);
    if sw.truth(i).map(|t| t.mission_count as usize) != Some(items.len()) {
        return Err(SimError::Config(format!(
            "mission upload to vehicle {i} failed"
        )));
    }
    Ok(())
}

/// Flies `vehicles` (default config otherwise) through `minutes` of a repeating survey in
/// lockstep at `cfg.physics_hz`, serialising every frame the vehicles emit.
pub fn lockstep_mission(mut cfg: SimConfig, minutes: f64) -> Result<LockstepReport, SimError> {
    // A pack large enough that the survey, not the battery failsafe, fills the hour.
    cfg.battery.capacity_wh = cfg.battery.capacity_wh.max(1200.0);
    let start = Instant::now();
    let cpu0 = thread_cpu_time();
    let mut sw = Swarm::new(cfg.clone())?;
    let mut sink = Sink::default();
    // Arm once every estimator has aligned (its position estimate; they refuse before).
    sw.step(Duration::from_secs(1));
    while !sw.truths().iter().all(|t| t.position_estimate) {
        if sw.now().as_millis() > 120_000 {
            return Err(SimError::Config(
                "no position estimate 2 minutes after boot".into(),
            ));
        }
        sw.step(Duration::from_millis(100));
    }
    for i in 0..sw.len() {
        sink.drain(&mut sw, i);
        let items = survey(&sw, i, 10, 400.0, 40.0);
        upload(&mut sw, i, &items, &mut sink)?;
        let flavour = sw.truth(i).map(|t| t.flavour).unwrap_or_default();
        match flavour {
            Flavour::Px4 => {
                command(
                    &mut sw,
                    i,
                    MavCmd::MAV_CMD_DO_SET_MODE,
                    [1.0, 4.0, 4.0, 0.0, 0.0, 0.0, 0.0],
                    &mut sink,
                );
                command(
                    &mut sw,
                    i,
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    &mut sink,
                );
            }
            Flavour::ArduPilot => {
                command(
                    &mut sw,
                    i,
                    MavCmd::MAV_CMD_DO_SET_MODE,
                    [1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    &mut sink,
                );
                command(
                    &mut sw,
                    i,
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    &mut sink,
                );
                command(
                    &mut sw,
                    i,
                    MavCmd::MAV_CMD_MISSION_START,
                    [0.0; 7],
                    &mut sink,
                );
            }
        }
    }
    let step = Duration::from_millis(cfg.physics_step_ms());
    let steps = (minutes * 60_000.0 / step.as_millis() as f64).round() as u64;
    for _ in 0..steps {
        sw.step(step);
        for i in 0..sw.len() {
            sink.drain(&mut sw, i);
        }
    }
    let wall_s = start.elapsed().as_secs_f64();
    let cpu_s = match (cpu0, thread_cpu_time()) {
        (Some(a), Some(b)) => b.saturating_sub(a).as_secs_f64(),
        _ => wall_s,
    };
    let simulated_s = sw.now().as_secs_f64();
    Ok(LockstepReport {
        vehicles: sw.len(),
        physics_hz: cfg.physics_hz,
        simulated_s,
        wall_s,
        cpu_s,
        realtime_factor: simulated_s / cpu_s.max(1e-9),
        frames_encoded: sink.frames,
        bytes_encoded: sink.bytes,
        waypoints_reached: sink.reached,
    })
}

/// Measured rate of one message on one vehicle.
#[derive(Debug, Clone, Serialize)]
pub struct RateReport {
    pub system_id: u8,
    pub message: &'static str,
    pub configured_hz: f64,
    pub measured_hz: f64,
    pub error_pct: f64,
}

/// Starts `cfg` (PX4 flavour forced, real time) on real sockets, listens like MAVSDK does on
/// each vehicle's remote port, and measures telemetry rates over `seconds`.
pub fn realtime_rates(mut cfg: SimConfig, seconds: f64) -> Result<Vec<RateReport>, SimError> {
    cfg.flavour = Flavour::Px4;
    cfg.overrides.clear();
    cfg.speedup = 1.0;
    cfg.ports.px4_gcs_link = false;
    let mut socks = Vec::new();
    for i in 0..cfg.vehicles {
        let addr = std::net::SocketAddr::new(
            cfg.ports.remote,
            cfg.ports.px4_remote_base + i as u16 + cfg.ports.port_offset,
        );
        let s = UdpSocket::bind(addr).map_err(|source| SimError::Bind {
            what: "rate-check client",
            addr,
            source,
        })?;
        s.set_read_timeout(Some(Duration::from_millis(5)))?;
        socks.push(s);
    }
    let sim = runner::spawn(cfg.clone())?;
    let warmup = Instant::now();
    let mut buf = vec![0u8; 2048];
    let mut decoders: Vec<FrameDecoder> = (0..socks.len()).map(|_| FrameDecoder::new()).collect();
    // Let the streams settle, then count.
    while warmup.elapsed() < Duration::from_millis(500) {
        for s in &socks {
            while s.recv_from(&mut buf).is_ok() {}
        }
    }
    let mut counts: HashMap<(u8, u32), u64> = HashMap::new();
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < seconds {
        for (k, s) in socks.iter().enumerate() {
            while let Ok((n, _)) = s.recv_from(&mut buf) {
                for (h, m) in decoders[k].push_datagram(&buf[..n]) {
                    *counts
                        .entry((h.system_id as u8, m.message_id()))
                        .or_default() += 1;
                }
            }
        }
    }
    let elapsed = t0.elapsed().as_secs_f64();
    sim.shutdown();
    let r = &cfg.telemetry;
    let streams = [
        ("HEARTBEAT", 0u32, r.heartbeat_hz),
        ("GLOBAL_POSITION_INT", 33, r.global_position_int_hz),
        ("LOCAL_POSITION_NED", 32, r.local_position_ned_hz),
        ("ATTITUDE", 30, r.attitude_hz),
        ("GPS_RAW_INT", 24, r.gps_raw_int_hz),
        ("VFR_HUD", 74, r.vfr_hud_hz),
    ];
    let mut out = Vec::new();
    for i in 0..cfg.vehicles {
        let sys = (i + 1) as u8;
        for (name, id, hz) in streams {
            if hz <= 0.0 {
                continue;
            }
            let n = counts.get(&(sys, id)).copied().unwrap_or(0) as f64;
            let measured = n / elapsed;
            out.push(RateReport {
                system_id: sys,
                message: name,
                configured_hz: hz,
                measured_hz: measured,
                error_pct: (measured - hz) / hz * 100.0,
            });
        }
    }
    Ok(out)
}
