//! From a profile's texts to its tables: every name looked up in the DBC of
//! its bus, every unit checked, every problem kept with its place.

use std::sync::Arc;

use super::spec::{IntegrityKind, Name, ProfileSpec, SignalRef, TracksSpec};
use super::{
    BusInfo, BusLookup, Carried, CmdSignals, Flag, Input, MAX_BUSES, MAX_TRACKS, NO_INPUT, Need,
    Output, Problem, ProfileError, Protection, Quantity, Range, Role, Sig, Sources, StatusSignals,
    TrackSelection, TxMessage, Unit, Vehicle, WheelSignals,
};
use crate::dbc::{Database, MessageDef, Place, SignalDef, line_at};
use crate::integrity::{Checksum, Counter};
use crate::layout::Layout;
use crate::{CtrlState, FaultCode};

/// The profile's text as its spec; a TOML error names its line.
pub(super) fn parse(file: &str, text: &str) -> Result<ProfileSpec, ProfileError> {
    toml::from_str(text).map_err(|e| ProfileError::Toml {
        at: Place {
            file: Arc::from(file),
            line: e.span().map_or(0, |s| line_at(text, s.start)),
        },
        message: e.message().trim().to_string(),
    })
}

/// The name closest to `want` among `names`, if one is close (a typo).
fn closest<'a>(want: &str, names: impl Iterator<Item = &'a str>) -> Option<&'a str> {
    let distance = |a: &str, b: &str| {
        let b: Vec<char> = b.chars().collect();
        let mut row: Vec<usize> = (0..=b.len()).collect();
        for (i, ca) in a.chars().enumerate() {
            let mut prev = row[0];
            row[0] = i + 1;
            for (j, cb) in b.iter().enumerate() {
                let here = row[j + 1];
                row[j + 1] = (prev + usize::from(ca != *cb))
                    .min(row[j] + 1)
                    .min(here + 1);
                prev = here;
            }
        }
        row[b.len()]
    };
    names
        .map(|n| (distance(want, n), n))
        .filter(|&(d, n)| d <= 1 + n.len() / 4)
        .min_by_key(|&(d, _)| d)
        .map(|(_, n)| n)
}

fn did_you_mean(s: Option<&str>) -> String {
    s.map(|n| format!(" (did you mean {n}?)"))
        .unwrap_or_default()
}

struct Bus {
    name: String,
    interface: String,
    db: Database,
    integrity: IntegrityKind,
    files: Vec<String>,
}

/// What is being built, and every problem found so far.
struct Ctx<'a> {
    file: Arc<str>,
    text: &'a str,
    spec: &'a ProfileSpec,
    buses: Vec<Bus>,
    problems: Vec<Problem>,
    inputs: Vec<Input>,
    /// The input each entry of `inputs` is, for "two inputs on one identifier".
    what: Vec<&'static str>,
    carried: Vec<Carried>,
}

impl<'a> Ctx<'a> {
    fn at(&self, n: &Name) -> Place {
        Place {
            file: Arc::clone(&self.file),
            line: line_at(self.text, n.span().start),
        }
    }

    fn problem(&mut self, at: Place, message: String) {
        self.problems.push(Problem { at, message });
    }

    /// The bus a role names, or the only one.
    fn bus(&mut self, bus: Option<&Name>, near: &Name) -> Option<u8> {
        match bus {
            Some(b) => {
                let k = self.buses.iter().position(|x| x.name == *b.get_ref());
                if k.is_none() {
                    let names: Vec<_> = self.buses.iter().map(|x| x.name.as_str()).collect();
                    let msg = format!(
                        "no bus {} in this profile (its buses: {}){}",
                        b.get_ref(),
                        names.join(", "),
                        did_you_mean(closest(b.get_ref(), names.iter().copied()))
                    );
                    self.problem(self.at(b), msg);
                }
                k.and_then(|k| u8::try_from(k).ok())
            }
            None if self.buses.len() == 1 => Some(0),
            None => {
                let msg = format!(
                    "{}: name its bus (`bus = ...`): this profile has {}",
                    near.get_ref(),
                    self.buses
                        .iter()
                        .map(|x| x.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                );
                self.problem(self.at(near), msg);
                None
            }
        }
    }

    fn message(&mut self, bus: u8, name: &Name) -> Option<MessageDef> {
        let b = &self.buses[usize::from(bus)];
        if let Some(m) = b.db.message(name.get_ref()) {
            if m.extended && m.id < 0x800 {
                let msg = format!(
                    "{}: an extended identifier of 0x{:X}: felbrake tells standard from extended identifiers by their value, so one of 0x7FF or less is read as standard",
                    m.name, m.id
                );
                self.problem(m.at.clone(), msg);
                return None;
            }
            return Some(m.clone());
        }
        let msg = format!(
            "no message {} on bus {} (in {}){}",
            name.get_ref(),
            b.name,
            b.files.join(", "),
            did_you_mean(closest(
                name.get_ref(),
                b.db.messages.iter().map(|m| m.name.as_str())
            ))
        );
        self.problem(self.at(name), msg);
        None
    }

    /// A signal of `m` with a layout felbrake can read.
    fn signal_def(&mut self, m: &MessageDef, name: &Name) -> Option<(SignalDef, Layout)> {
        let Some(s) = m.signal(name.get_ref()) else {
            let msg = format!(
                "message {} has no signal {}{}",
                m.name,
                name.get_ref(),
                did_you_mean(closest(
                    name.get_ref(),
                    m.signals.iter().map(|s| s.name.as_str())
                ))
            );
            self.problem(self.at(name), msg);
            return None;
        };
        let why = match s.layout {
            Err(e) => Some(e.to_string()),
            Ok(_) if s.multiplexed => {
                Some("it is multiplexed: felbrake reads plain signals".into())
            }
            Ok(_) if s.float => Some("it is a float: felbrake reads integer signals".into()),
            Ok(l) if l.len() > 63 => Some("it is wider than 63 bits".into()),
            Ok(l) if l.byte_span().1 >= m.len => {
                Some(format!("it lies past the message's {} bytes", m.len))
            }
            Ok(_) => None,
        };
        match (why, s.layout) {
            (None, Ok(l)) => Some((s.clone(), l)),
            (why, _) => {
                let msg = format!(
                    "{}.{}: {}",
                    m.name,
                    s.name,
                    why.unwrap_or_else(|| "it cannot be read".into())
                );
                self.problem(s.at.clone(), msg);
                None
            }
        }
    }

    /// A signal read as `q`, in the profile's unit or the DBC's.
    fn sig(
        &mut self,
        m: &MessageDef,
        name: &Name,
        q: Quantity,
        unit: Option<&str>,
        pa_per_unit: Option<f64>,
    ) -> Option<(Sig, SignalDef)> {
        let (s, layout) = self.signal_def(m, name)?;
        let text = unit.unwrap_or(&s.unit);
        let Some(unit) = Unit::parse(text, q, pa_per_unit) else {
            let msg = if text == "raw" {
                format!(
                    "{}.{}: unit raw needs pa_per_unit, the pascals of one raw step",
                    m.name, s.name
                )
            } else {
                format!(
                    "{}.{} is in {:?}, which is not {}: give its unit (`unit = ...`)",
                    m.name,
                    s.name,
                    text,
                    q.describe()
                )
            };
            self.problem(self.at(name), msg);
            return None;
        };
        Some((Sig { layout, unit }, s))
    }

    fn flag(&mut self, m: &MessageDef, name: &Name, invert: bool) -> Option<Flag> {
        self.signal_def(m, name)
            .map(|(_, layout)| Flag { layout, invert })
    }

    /// What `s` carries, in felbrake's unit; the DBC's range where stated.
    fn carry(&mut self, s: &SignalDef, sig: &Sig, need: Need, m: &MessageDef, at: Place) {
        let (lo, hi) = s.range.unwrap_or_else(|| sig.layout.physical_bounds());
        let (a, b) = (sig.unit.to_si(lo), sig.unit.to_si(hi));
        self.carried.push(Carried {
            need,
            lo: a.min(b),
            hi: a.max(b),
            at,
            what: format!("{}.{}", m.name, s.name),
        });
    }

    /// The settings of message `name` on bus `bus`.
    fn settings(&self, bus: u8, name: &str) -> Option<&'a super::spec::MessageSpec> {
        let spec = self.spec;
        spec.message.iter().find(|s| {
            s.name.get_ref() == name
                && match &s.bus {
                    Some(b) => self.buses[usize::from(bus)].name == *b.get_ref(),
                    None => true,
                }
        })
    }

    /// The checksum and counter of `m` as the bus or its settings say.
    fn protection(&mut self, bus: u8, m: &MessageDef, near: &Name) -> Option<Protection> {
        let set = self.settings(bus, &m.name);
        let kind = set
            .and_then(|s| s.integrity)
            .unwrap_or(self.buses[usize::from(bus)].integrity);
        let named = |n: Option<&Name>, default: &str| {
            n.cloned()
                .unwrap_or_else(|| Name::new(near.span(), default.to_string()))
        };
        let checksum_name = named(set.and_then(|s| s.checksum.as_ref()), "CHECKSUM");
        let counter_name = named(set.and_then(|s| s.counter.as_ref()), "COUNTER");
        let counter = match kind {
            IntegrityKind::FelbrakeE2e | IntegrityKind::Counter => {
                Some(self.counter(m, &counter_name)?)
            }
            IntegrityKind::ToyotaChecksum => match set.and_then(|s| s.counter.as_ref()) {
                Some(n) => Some(self.counter(m, n)?),
                None => None,
            },
            IntegrityKind::None => None,
        };
        let checksum = match kind {
            IntegrityKind::FelbrakeE2e => {
                self.checksum_at(m, &checksum_name, 0)?;
                let Some(data_id) = set.and_then(|s| s.data_id).or(m.e2e_data_id) else {
                    let msg = format!(
                        "{}: felbrake-e2e needs a data ID: E2E_DataID in its DBC, or data_id in a [[message]]",
                        m.name
                    );
                    self.problem(self.at(near), msg);
                    return None;
                };
                Checksum::E2eP01 { data_id }
            }
            IntegrityKind::ToyotaChecksum => {
                self.checksum_at(m, &checksum_name, m.len.saturating_sub(1))?;
                Checksum::Toyota
            }
            IntegrityKind::Counter | IntegrityKind::None => Checksum::None,
        };
        Some(Protection { checksum, counter })
    }

    fn checksum_at(&mut self, m: &MessageDef, name: &Name, byte: usize) -> Option<()> {
        let (s, l) = self.signal_def(m, name)?;
        if l.len() != 8 || l.byte_span() != (byte, byte) {
            let msg = format!(
                "{}.{}: the checksum must be byte {byte}, all 8 bits, for this scheme",
                m.name, s.name
            );
            self.problem(s.at.clone(), msg);
            return None;
        }
        Some(())
    }

    fn counter(&mut self, m: &MessageDef, name: &Name) -> Option<Counter> {
        let (s, l) = self.signal_def(m, name)?;
        if l.len() > 8 || l.signed() {
            let msg = format!(
                "{}.{}: a counter is unsigned and at most 8 bits",
                m.name, s.name
            );
            self.problem(s.at.clone(), msg);
            return None;
        }
        let values = 1u16 << l.len();
        let modulus = match s.range {
            Some((_, max)) if max >= 1.0 && max < f64::from(values) => max as u16 + 1,
            _ => values,
        };
        Some(Counter {
            layout: l,
            modulus: modulus.max(2),
        })
    }

    fn period(
        &mut self,
        bus: u8,
        m: &MessageDef,
        near: &Name,
        fallback: Option<u32>,
    ) -> Option<u32> {
        let p = self
            .settings(bus, &m.name)
            .and_then(|s| s.period_ms)
            .or(m.cycle_time_ms)
            .or(fallback)
            .filter(|&p| p > 0);
        if p.is_none() {
            let msg = format!(
                "{}: no cycle time (GenMsgCycleTime in its DBC): give period_ms in a [[message]]",
                m.name
            );
            self.problem(self.at(near), msg);
        }
        p
    }

    /// An input for message `m` on `bus`, its protection and settings
    /// looked up; a driver's control joins the driver input already on the
    /// same message. `period` is a cycle time for a message whose DBC and
    /// settings give none (the radar's tracks, one for all).
    #[allow(clippy::too_many_arguments)]
    fn add(
        &mut self,
        bus: u8,
        m: &MessageDef,
        near: &Name,
        what: &'static str,
        role: Role,
        ranges: Vec<Range>,
        period: Option<u32>,
    ) {
        if let Some(k) = self
            .inputs
            .iter()
            .position(|i| i.bus == bus && i.id == m.id)
        {
            match (&mut self.inputs[k].role, role) {
                (
                    Role::Driver {
                        arm,
                        brake_pedal,
                        accelerator,
                    },
                    Role::Driver {
                        arm: a,
                        brake_pedal: b,
                        accelerator: c,
                    },
                ) => {
                    *arm = arm.or(a);
                    *brake_pedal = brake_pedal.or(b);
                    *accelerator = accelerator.or(c);
                    self.inputs[k].ranges.extend(ranges);
                }
                _ => {
                    let msg = format!(
                        "two inputs on identifier 0x{:X} ({}) of bus {}: {} and {}",
                        m.id,
                        m.name,
                        self.buses[usize::from(bus)].name,
                        self.what[k],
                        what
                    );
                    self.problem(self.at(near), msg);
                }
            }
            return;
        }
        let (Some(protection), Some(period_ms)) = (
            self.protection(bus, m, near),
            self.period(bus, m, near, period),
        ) else {
            return;
        };
        let names = self
            .settings(bus, &m.name)
            .map(|s| s.faults.clone())
            .unwrap_or_default();
        let faults = names
            .iter()
            .filter_map(|f| self.flag(m, f, false))
            .collect();
        let payload = payload(m, &protection);
        self.inputs.push(Input {
            bus,
            id: m.id,
            name: m.name.clone(),
            len: m.len as u8,
            period_ms,
            protection,
            faults,
            ranges,
            role,
            payload,
        });
        self.what.push(what);
    }
}

/// Every signal of `m` but its checksum and counter, with its range.
fn payload(m: &MessageDef, p: &Protection) -> Vec<Range> {
    let skip = |l: &Layout| {
        let ck = p
            .checksum
            .byte(m.len)
            .is_some_and(|b| l.byte_span() == (b, b) && l.len() == 8);
        let ctr = p.counter.is_some_and(|c| c.layout == *l);
        ck || ctr
    };
    m.signals
        .iter()
        .filter(|s| !s.multiplexed && !s.float)
        .filter_map(|s| s.layout.ok().map(|l| (s, l)))
        .filter(|(_, l)| !skip(l) && l.byte_span().1 < m.len)
        .map(|(s, l)| {
            let (min, max) = s.range.unwrap_or_else(|| l.physical_bounds());
            Range {
                layout: l,
                min,
                max,
            }
        })
        .collect()
}

/// The DBC range of a read signal, if it states one.
fn range(s: &SignalDef, sig: &Sig) -> Option<Range> {
    s.range.map(|(min, max)| Range {
        layout: sig.layout,
        min,
        max,
    })
}

/// A signal to send: its range (the field's where the DBC states none).
fn out_range(s: &SignalDef, l: Layout) -> Range {
    let (min, max) = s.range.unwrap_or_else(|| l.physical_bounds());
    Range {
        layout: l,
        min,
        max,
    }
}

pub(super) fn build(sources: Arc<Sources>) -> Result<Vehicle, ProfileError> {
    let spec = parse(&sources.profile_name, &sources.profile)?;
    let mut cx = Ctx {
        file: Arc::from(sources.profile_name.as_str()),
        text: &sources.profile,
        spec: &spec,
        buses: Vec::new(),
        problems: Vec::new(),
        inputs: Vec::new(),
        what: Vec::new(),
        carried: Vec::new(),
    };
    buses(&mut cx, &sources)?;
    if !cx.problems.is_empty() {
        return Err(ProfileError::Invalid(cx.problems));
    }
    wheels(&mut cx);
    let tracks = lead(&mut cx);
    pressure(&mut cx);
    driver(&mut cx);
    let output = output(&mut cx);
    settings_exist(&mut cx);
    let Some(output) = output.filter(|_| cx.problems.is_empty()) else {
        return Err(ProfileError::Invalid(cx.problems));
    };
    let lookup = lookup(&cx.inputs, cx.buses.len());
    Ok(Vehicle {
        name: spec.name.clone(),
        description: spec.description.clone(),
        buses: cx
            .buses
            .iter()
            .map(|b| BusInfo {
                name: b.name.clone(),
                interface: b.interface.clone(),
            })
            .collect(),
        inputs: cx.inputs,
        output,
        tracks,
        carried: cx.carried,
        lookup,
        sources,
    })
}

/// The buses and their databases; two messages on one identifier of a bus
/// are a problem, worded for the output where it is one of them.
fn buses(cx: &mut Ctx<'_>, sources: &Sources) -> Result<(), ProfileError> {
    if cx.spec.bus.is_empty() || cx.spec.bus.len() > MAX_BUSES {
        let at = Place {
            file: Arc::clone(&cx.file),
            line: 0,
        };
        cx.problem(
            at,
            format!("a profile has 1 to {MAX_BUSES} [[bus]] entries"),
        );
        return Ok(());
    }
    let outputs = [
        cx.spec.output.brake_cmd.message.get_ref().clone(),
        cx.spec.output.status.message.get_ref().clone(),
    ];
    for b in &cx.spec.bus {
        if cx.buses.iter().any(|x| x.name == *b.name.get_ref()) {
            let msg = format!("bus {} is named twice", b.name.get_ref());
            cx.problem(cx.at(&b.name), msg);
        }
        let mut db = Database::default();
        let mut files = Vec::new();
        for f in &b.dbc {
            let text = sources
                .dbcs
                .iter()
                .find(|(n, _)| n == f.get_ref())
                .map(|(_, t)| t.as_str())
                .ok_or_else(|| ProfileError::Read {
                    path: f.get_ref().clone(),
                    source: std::io::Error::new(
                        std::io::ErrorKind::NotFound,
                        "not among the sources",
                    ),
                })?;
            let part = Database::parse(f.get_ref(), text)?;
            files.push(f.get_ref().clone());
            for m in part.messages {
                if let Some(o) = db
                    .messages
                    .iter()
                    .find(|o| o.id == m.id && o.extended == m.extended)
                {
                    let out = [&m, o].into_iter().find(|x| outputs.contains(&x.name));
                    let msg = match out {
                        Some(x) => {
                            let other = if std::ptr::eq(x, &m) { o } else { &m };
                            format!(
                                "the output {}'s identifier 0x{:X} is {}'s on bus {} ({}): felbrake would transmit on it",
                                x.name,
                                m.id,
                                other.name,
                                b.name.get_ref(),
                                other.at
                            )
                        }
                        None => format!(
                            "message {} has identifier 0x{:X} on bus {}, as {} has ({})",
                            m.name,
                            m.id,
                            b.name.get_ref(),
                            o.name,
                            o.at
                        ),
                    };
                    cx.problem(m.at.clone(), msg);
                } else {
                    db.messages.push(m);
                }
            }
        }
        cx.buses.push(Bus {
            name: b.name.get_ref().clone(),
            interface: b.interface.clone(),
            db,
            integrity: b.integrity,
            files,
        });
    }
    Ok(())
}

fn wheels(cx: &mut Ctx<'_>) {
    let w = &cx.spec.wheel_speeds;
    let Some(bus) = cx.bus(w.bus.as_ref(), &w.message) else {
        return;
    };
    let Some(m) = cx.message(bus, &w.message) else {
        return;
    };
    let unit = w.unit.as_deref();
    let one = |cx: &mut Ctx<'_>, n: &Name| {
        let (sig, s) = cx.sig(&m, n, Quantity::Speed, unit, None)?;
        let at = cx.at(n);
        cx.carry(&s, &sig, Need::Speed, &m, at);
        Some((sig, range(&s, &sig)))
    };
    let (role, ranges) = match (&w.wheels, &w.speed) {
        (Some(names), None) if names.len() == 4 => {
            let got: Vec<_> = names.iter().filter_map(|n| one(cx, n)).collect();
            let Ok(four) = <[(Sig, Option<Range>); 4]>::try_from(got) else {
                return;
            };
            (
                WheelSignals::Four(four.map(|(s, _)| s)),
                four.iter().filter_map(|(_, r)| *r).collect(),
            )
        }
        (None, Some(n)) => {
            let Some((s, r)) = one(cx, n) else { return };
            (WheelSignals::One(s), r.into_iter().collect())
        }
        _ => {
            let msg = "wheel_speeds: give `wheels` (four signals: FL, FR, RL, RR) or `speed` (one)"
                .to_string();
            cx.problem(cx.at(&w.message), msg);
            return;
        }
    };
    cx.add(
        bus,
        &m,
        &w.message,
        "wheel_speeds",
        Role::Wheels(role),
        ranges,
        None,
    );
}

fn lead(cx: &mut Ctx<'_>) -> Option<TrackSelection> {
    let l = &cx.spec.lead;
    match (&l.object, &l.tracks) {
        (Some(o), None) => {
            let bus = cx.bus(o.bus.as_ref(), &o.message)?;
            let m = cx.message(bus, &o.message)?;
            let valid = cx.flag(&m, &o.valid, false);
            let d = cx.sig(&m, &o.distance, Quantity::Distance, None, None);
            let v = cx.sig(&m, &o.rel_speed, Quantity::Speed, None, None);
            let (valid, (d, ds), (v, vs)) = (valid?, d?, v?);
            let (ad, av) = (cx.at(&o.distance), cx.at(&o.rel_speed));
            cx.carry(&ds, &d, Need::Distance, &m, ad);
            cx.carry(&vs, &v, Need::ClosingSpeed, &m, av);
            let ranges = [range(&ds, &d), range(&vs, &v)]
                .into_iter()
                .flatten()
                .collect();
            let role = Role::Object {
                valid,
                distance: d,
                rel_speed: v,
            };
            cx.add(bus, &m, &o.message, "lead", role, ranges, None);
            None
        }
        (None, Some(t)) => tracks(cx, t),
        _ => {
            let at = Place {
                file: Arc::clone(&cx.file),
                line: 0,
            };
            cx.problem(
                at,
                "lead: give [lead.object] or [lead.tracks], one of them".into(),
            );
            None
        }
    }
}

fn tracks(cx: &mut Ctx<'_>, t: &TracksSpec) -> Option<TrackSelection> {
    let bus = cx.bus(t.bus.as_ref(), &t.a_message)?;
    let count = usize::from(t.count);
    let mut ok = true;
    let mut bad = |cx: &mut Ctx<'_>, n: &Name, msg: String| {
        cx.problem(cx.at(n), msg);
        ok = false;
    };
    if !(1..=MAX_TRACKS).contains(&count) {
        bad(
            cx,
            &t.a_message,
            format!("lead.tracks.count = {count}: must be 1 to {MAX_TRACKS}"),
        );
    }
    for n in std::iter::once(&t.a_message).chain(t.b_message.as_ref()) {
        if !n.get_ref().contains("{n}") {
            bad(
                cx,
                n,
                format!(
                    "{}: a slot's message name holds {{n}} for its number",
                    n.get_ref()
                ),
            );
        }
    }
    if !(t.half_width_m.is_finite() && t.half_width_m > 0.0 && t.half_width_m <= 10.0) {
        bad(
            cx,
            &t.a_message,
            format!(
                "lead.tracks.half_width_m = {}: must be above 0 and at most 10",
                t.half_width_m
            ),
        );
    }
    if !(1..=20).contains(&t.confirm_frames) {
        bad(
            cx,
            &t.a_message,
            format!(
                "lead.tracks.confirm_frames = {}: must be 1 to 20",
                t.confirm_frames
            ),
        );
    }
    if !(t.min_score.is_finite() && t.min_score >= 0.0) {
        bad(
            cx,
            &t.a_message,
            format!(
                "lead.tracks.min_score = {}: must be 0 or above",
                t.min_score
            ),
        );
    }
    if !ok {
        return None;
    }
    let named = |pattern: &Name, k: usize| {
        Name::new(
            pattern.span(),
            pattern
                .get_ref()
                .replace("{n}", &(t.first as usize + k).to_string()),
        )
    };
    let need_lateral = Need::Fixed {
        lo: -t.half_width_m,
        hi: t.half_width_m,
        why: "the path's half width (lead.tracks.half_width_m)",
    };
    for k in 0..count {
        let slot = k as u8;
        let a_name = named(&t.a_message, k);
        let Some(a) = cx.message(bus, &a_name) else {
            continue;
        };
        let d = cx.sig(&a, &t.distance, Quantity::Distance, None, None);
        let y = cx.sig(&a, &t.lateral, Quantity::Distance, None, None);
        let v = cx.sig(&a, &t.rel_speed, Quantity::Speed, None, None);
        let valid = cx.flag(&a, &t.valid, false);
        let new_track = t.new_track.as_ref().map(|n| cx.flag(&a, n, false));
        let (Some((d, ds)), Some((y, ys)), Some((v, vs)), Some(valid)) = (d, y, v, valid) else {
            continue;
        };
        if k == 0 {
            let (ad, ay, av) = (cx.at(&t.distance), cx.at(&t.lateral), cx.at(&t.rel_speed));
            cx.carry(&ds, &d, Need::Distance, &a, ad);
            cx.carry(&ys, &y, need_lateral, &a, ay);
            cx.carry(&vs, &v, Need::ClosingSpeed, &a, av);
        }
        let ranges = [range(&ds, &d), range(&ys, &y), range(&vs, &v)]
            .into_iter()
            .flatten()
            .collect();
        let role = Role::TrackA {
            slot,
            distance: d,
            lateral: y,
            rel_speed: v,
            valid,
            new_track: new_track.flatten(),
        };
        cx.add(bus, &a, &a_name, "lead", role, ranges, t.period_ms);
        if let Some(b_pattern) = &t.b_message {
            let b_name = named(b_pattern, k);
            let Some(b) = cx.message(bus, &b_name) else {
                continue;
            };
            let score = match &t.score {
                Some(n) => match cx.sig(&b, n, Quantity::Plain, Some(""), None) {
                    Some((s, _)) => Some(s),
                    None => continue,
                },
                None => None,
            };
            let role = Role::TrackB { slot, score };
            cx.add(bus, &b, &b_name, "lead", role, Vec::new(), t.period_ms);
        }
    }
    if t.score.is_some() && t.b_message.is_none() {
        let msg = "lead.tracks.score is read from b_message: name it".to_string();
        cx.problem(cx.at(&t.a_message), msg);
    }
    Some(TrackSelection {
        count: t.count,
        half_width_m: t.half_width_m,
        confirm_frames: t.confirm_frames,
        min_score: t.min_score,
        scored: t.score.is_some(),
    })
}

fn pressure(cx: &mut Ctx<'_>) {
    let Some(p) = &cx.spec.brake_pressure else {
        return;
    };
    let Some(bus) = cx.bus(p.bus.as_ref(), &p.message) else {
        return;
    };
    let Some(m) = cx.message(bus, &p.message) else {
        return;
    };
    let Some((sig, s)) = cx.sig(
        &m,
        &p.signal,
        Quantity::Pressure,
        p.unit.as_deref(),
        p.pa_per_unit,
    ) else {
        return;
    };
    let ranges = range(&s, &sig).into_iter().collect();
    cx.add(
        bus,
        &m,
        &p.message,
        "brake_pressure",
        Role::Pressure(sig),
        ranges,
        None,
    );
}

fn driver(cx: &mut Ctx<'_>) {
    let d = &cx.spec.driver;
    let flag = |cx: &mut Ctx<'_>, r: &SignalRef, arm: bool| {
        let bus = cx.bus(r.bus.as_ref(), &r.message)?;
        let m = cx.message(bus, &r.message)?;
        let f = cx.flag(&m, &r.signal, r.invert)?;
        let role = if arm {
            Role::Driver {
                arm: Some(f),
                brake_pedal: None,
                accelerator: None,
            }
        } else {
            Role::Driver {
                arm: None,
                brake_pedal: Some(f),
                accelerator: None,
            }
        };
        let ranges = m
            .signal(r.signal.get_ref())
            .and_then(|s| s.range)
            .map(|(min, max)| Range {
                layout: f.layout,
                min,
                max,
            });
        cx.add(
            bus,
            &m,
            &r.message,
            "driver",
            role,
            ranges.into_iter().collect(),
            None,
        );
        Some(())
    };
    let _ = flag(cx, &d.arm, true);
    let _ = flag(cx, &d.brake_pedal, false);
    let a = &d.accelerator;
    let Some(bus) = cx.bus(a.bus.as_ref(), &a.message) else {
        return;
    };
    let Some(m) = cx.message(bus, &a.message) else {
        return;
    };
    let Some((sig, s)) = cx.sig(&m, &a.signal, Quantity::Travel, a.unit.as_deref(), None) else {
        return;
    };
    let at = cx.at(&a.signal);
    cx.carry(&s, &sig, Need::Accelerator, &m, at);
    let role = Role::Driver {
        arm: None,
        brake_pedal: None,
        accelerator: Some(sig),
    };
    cx.add(
        bus,
        &m,
        &a.message,
        "driver",
        role,
        range(&s, &sig).into_iter().collect(),
        None,
    );
}

fn output(cx: &mut Ctx<'_>) -> Option<Output> {
    let o = &cx.spec.output;
    let c = &o.brake_cmd;
    let st = &o.status;
    let bus = cx.bus(o.bus.as_ref(), &c.message)?;
    let cmd_m = cx.message(bus, &c.message);
    let st_m = cx.message(bus, &st.message);
    let (cmd_m, st_m) = (cmd_m?, st_m?);
    if cx
        .inputs
        .iter()
        .any(|i| i.bus == bus && (i.id == cmd_m.id || i.id == st_m.id))
    {
        let msg = "an output is also an input: felbrake would read its own frames".to_string();
        cx.problem(cx.at(&c.message), msg);
    }
    let tx = |cx: &mut Ctx<'_>, m: &MessageDef, near: &Name| {
        Some(TxMessage {
            id: m.id,
            name: m.name.clone(),
            len: m.len as u8,
            protection: cx.protection(bus, m, near)?,
        })
    };
    let cmd = tx(cx, &cmd_m, &c.message);
    let status = tx(cx, &st_m, &st.message);
    let out = |cx: &mut Ctx<'_>, m: &MessageDef, n: &Name, q: Quantity, need: Option<Need>| {
        let (sig, s) = cx.sig(m, n, q, None, None)?;
        if let Some(need) = need {
            let at = cx.at(n);
            cx.carry(&s, &sig, need, m, at);
        }
        Some((out_range(&s, sig.layout), sig.unit))
    };
    let request = cx.flag(&cmd_m, &c.request, false);
    let current = out(
        cx,
        &cmd_m,
        &c.current,
        Quantity::Current,
        Some(Need::Current),
    );
    let ramp = out(cx, &cmd_m, &c.ramp, Quantity::Time, Some(Need::Ramp));
    let state_need = Need::Fixed {
        lo: 0.0,
        hi: f64::from(CtrlState::Fault as u8),
        why: "every supervisor state",
    };
    let fault_need = Need::Fixed {
        lo: 0.0,
        hi: f64::from(FaultCode::PressureStale as u8),
        why: "every fault code",
    };
    let state = out(cx, &st_m, &st.state, Quantity::Plain, Some(state_need));
    let fault = out(cx, &st_m, &st.fault, Quantity::Plain, Some(fault_need));
    let floor = cx.flag(&st_m, &st.floor, false);
    let i_ff = out(cx, &st_m, &st.i_ff, Quantity::Current, None);
    let i_fb = out(cx, &st_m, &st.i_fb, Quantity::Current, None);
    let v_desired = out(cx, &st_m, &st.v_desired, Quantity::Speed, Some(Need::Speed));
    Some(Output {
        bus,
        cmd: cmd?,
        cmd_signals: CmdSignals {
            request: request?,
            current: current?,
            ramp: ramp?,
        },
        status: status?,
        status_signals: StatusSignals {
            state: state?.0,
            fault: fault?.0,
            floor: floor?,
            i_ff: i_ff?,
            i_fb: i_fb?,
            v_desired: v_desired?,
        },
    })
}

/// Every `[[message]]` names a message of its bus.
fn settings_exist(cx: &mut Ctx<'_>) {
    let spec = cx.spec;
    for s in &spec.message {
        let bus = match &s.bus {
            Some(_) => cx.bus(s.bus.as_ref(), &s.name),
            None => (0..cx.buses.len())
                .find(|&k| cx.buses[k].db.message(s.name.get_ref()).is_some())
                .map(|k| k as u8)
                .or(Some(0)),
        };
        if let Some(bus) = bus {
            let _ = cx.message(bus, &s.name);
        }
    }
}

fn lookup(inputs: &[Input], buses: usize) -> Vec<BusLookup> {
    let mut out: Vec<BusLookup> = (0..buses)
        .map(|_| BusLookup {
            standard: Box::new([NO_INPUT; 2048]),
            extended: Vec::new(),
        })
        .collect();
    for (k, i) in inputs.iter().enumerate() {
        let b = &mut out[usize::from(i.bus)];
        let k = u16::try_from(k).unwrap_or(NO_INPUT);
        if i.id < 0x800 {
            b.standard[i.id as usize] = k;
        } else {
            b.extended.push((i.id, k));
        }
    }
    for b in &mut out {
        b.extended.sort_unstable();
    }
    out
}
