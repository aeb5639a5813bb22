//! A car's CAN database, read from its DBC files by the `can-dbc` crate and
//! kept as what felbrake needs of it: every message with its identifier,
//! length, cycle time (`GenMsgCycleTime`) and E2E data ID (`E2E_DataID`),
//! every signal with its [`Layout`], range and unit, and the file and line
//! each was defined at, so that an error can point at it.
//!
//! A bus's database may come from several files (opendbc's Toyota imports
//! two into a third); a message defined twice on one bus is an error that
//! names both places.

use std::sync::Arc;

use crate::layout::{ByteOrder, Layout, LayoutError};

/// Where something was defined: a file (as the profile names it) and a
/// 1-based line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Place {
    /// The file.
    pub file: Arc<str>,
    /// Line, from 1 (0: not known).
    pub line: usize,
}

impl std::fmt::Display for Place {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.line == 0 {
            write!(f, "{}", self.file)
        } else {
            write!(f, "{}:{}", self.file, self.line)
        }
    }
}

/// One signal of a message.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalDef {
    /// Name.
    pub name: String,
    /// Its bits and scaling, or why they do not fit 8 bytes.
    pub layout: Result<Layout, LayoutError>,
    /// The DBC's range, physical (`None` where the DBC gives `[0|0]`, its
    /// way of saying "not stated").
    pub range: Option<(f64, f64)>,
    /// Unit, as the DBC writes it.
    pub unit: String,
    /// Multiplexed (`mN`) or a multiplexer (`M`): felbrake reads neither.
    pub multiplexed: bool,
    /// An IEEE float (`SIG_VALTYPE_`): felbrake reads integers only.
    pub float: bool,
    /// Where it is defined.
    pub at: Place,
}

/// One message.
#[derive(Debug, Clone, PartialEq)]
pub struct MessageDef {
    /// Identifier (29 bits for an extended frame).
    pub id: u32,
    /// An extended (29-bit) identifier.
    pub extended: bool,
    /// Name.
    pub name: String,
    /// Data length, bytes.
    pub len: usize,
    /// Its signals, in DBC order.
    pub signals: Vec<SignalDef>,
    /// `GenMsgCycleTime`, ms, when stated (0 counts as not stated).
    pub cycle_time_ms: Option<u32>,
    /// `E2E_DataID`, when stated.
    pub e2e_data_id: Option<u16>,
    /// Where it is defined.
    pub at: Place,
}

impl MessageDef {
    /// The signal called `name`.
    pub fn signal(&self, name: &str) -> Option<&SignalDef> {
        self.signals.iter().find(|s| s.name == name)
    }
}

/// Why a DBC file cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DbcError {
    /// The text does not parse.
    #[error("{file}:{line}:{column}: the DBC does not parse: {message}")]
    Parse {
        /// The file.
        file: String,
        /// Line, from 1.
        line: usize,
        /// Column, from 1.
        column: usize,
        /// What the parser expected.
        message: String,
    },
    /// It parsed, but what it says cannot be (an 11-bit identifier above
    /// 0x7FF, a message longer than 8 bytes).
    #[error("{at}: {message}")]
    Invalid {
        /// Where.
        at: Place,
        /// What.
        message: String,
    },
    /// Two messages with one identifier on one bus.
    #[error("{second}: message {name2} has identifier 0x{id:X}, as {name1} has at {first}")]
    DuplicateId {
        /// The identifier.
        id: u32,
        /// The first definition.
        first: Place,
        /// Its name.
        name1: String,
        /// The second.
        second: Place,
        /// Its name.
        name2: String,
    },
}

/// The messages of one bus, from one or more DBC files.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Database {
    /// Every message, in the order the files define them.
    pub messages: Vec<MessageDef>,
}

/// The 1-based line of byte `offset` in `text`.
pub(crate) fn line_at(text: &str, offset: usize) -> usize {
    text.as_bytes()[..offset.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// Lines of the `BO_` and `SG_` definitions, in order: `can-dbc` keeps no
/// positions, and its messages and signals come in the text's order.
fn definition_lines(text: &str) -> Vec<(usize, bool)> {
    let mut out = Vec::new();
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        let t = line.trim_start();
        if t.starts_with("BO_ ") {
            out.push((line_at(text, offset), true));
        } else if t.starts_with("SG_ ") {
            out.push((line_at(text, offset), false));
        }
        offset += line.len();
    }
    out
}

fn attribute_u64(v: &can_dbc::AttributeValue) -> Option<u64> {
    match *v {
        can_dbc::AttributeValue::Uint(u) => Some(u),
        can_dbc::AttributeValue::Int(i) => u64::try_from(i).ok(),
        can_dbc::AttributeValue::Double(d) if d >= 0.0 && d.fract() == 0.0 => Some(d as u64),
        _ => None,
    }
}

fn numeric(v: &can_dbc::NumericValue) -> f64 {
    match *v {
        can_dbc::NumericValue::Uint(u) => u as f64,
        can_dbc::NumericValue::Int(i) => i as f64,
        can_dbc::NumericValue::Double(d) => d,
    }
}

impl Database {
    /// Parses one DBC file's text; `file` names it in errors.
    pub fn parse(file: &str, text: &str) -> Result<Self, DbcError> {
        let dbc = can_dbc::Dbc::try_from(text).map_err(|e| parse_error(file, text, &e))?;
        let file: Arc<str> = Arc::from(file);
        let mut lines = definition_lines(text).into_iter();
        let mut next_line = |message: bool| {
            lines
                .by_ref()
                .find(|&(_, m)| m == message)
                .map_or(0, |(l, _)| l)
        };
        let mut db = Self::default();
        for m in &dbc.messages {
            let at = Place {
                file: Arc::clone(&file),
                line: next_line(true),
            };
            let (id, extended) = match m.id {
                can_dbc::MessageId::Standard(id) => (u32::from(id), false),
                can_dbc::MessageId::Extended(id) => (id, true),
            };
            if !extended && id > 0x7FF {
                return Err(DbcError::Invalid {
                    at,
                    message: format!(
                        "message {} has the standard identifier {id} (0x{id:X}), beyond 11 bits",
                        m.name
                    ),
                });
            }
            let len = usize::try_from(m.size).unwrap_or(usize::MAX);
            if len > 8 {
                return Err(DbcError::Invalid {
                    at,
                    message: format!(
                        "message {} is {} bytes long: felbrake reads classic CAN (8 bytes at most)",
                        m.name, m.size
                    ),
                });
            }
            let attr = |name: &str| dbc.resolved_message_attribute(m.id, name);
            let signals = m
                .signals
                .iter()
                .map(|s| {
                    let at = Place {
                        file: Arc::clone(&file),
                        line: next_line(false),
                    };
                    signal_def(&dbc, m.id, s, at)
                })
                .collect();
            db.messages.push(MessageDef {
                id,
                extended,
                name: m.name.clone(),
                len,
                signals,
                cycle_time_ms: attr("GenMsgCycleTime")
                    .and_then(attribute_u64)
                    .and_then(|v| u32::try_from(v).ok())
                    .filter(|&v| v > 0),
                e2e_data_id: attr("E2E_DataID")
                    .and_then(attribute_u64)
                    .and_then(|v| u16::try_from(v).ok()),
                at,
            });
        }
        db.check_unique(0)?;
        Ok(db)
    }

    /// Adds another file's messages (a bus with several DBC files).
    pub fn merge(&mut self, other: Self) -> Result<(), DbcError> {
        let from = self.messages.len();
        self.messages.extend(other.messages);
        self.check_unique(from)
    }

    /// No message from `from` on shares an identifier with another.
    fn check_unique(&self, from: usize) -> Result<(), DbcError> {
        for (k, m) in self.messages.iter().enumerate().skip(from) {
            if let Some(first) = self.messages[..k]
                .iter()
                .find(|o| o.id == m.id && o.extended == m.extended)
            {
                return Err(DbcError::DuplicateId {
                    id: m.id,
                    first: first.at.clone(),
                    name1: first.name.clone(),
                    second: m.at.clone(),
                    name2: m.name.clone(),
                });
            }
        }
        Ok(())
    }

    /// The message called `name`.
    pub fn message(&self, name: &str) -> Option<&MessageDef> {
        self.messages.iter().find(|m| m.name == name)
    }

    /// The message with identifier `id`.
    pub fn message_by_id(&self, id: u32) -> Option<&MessageDef> {
        self.messages.iter().find(|m| m.id == id)
    }
}

fn signal_def(
    dbc: &can_dbc::Dbc,
    id: can_dbc::MessageId,
    s: &can_dbc::Signal,
    at: Place,
) -> SignalDef {
    let order = match s.byte_order {
        can_dbc::ByteOrder::LittleEndian => ByteOrder::Intel,
        can_dbc::ByteOrder::BigEndian => ByteOrder::Motorola,
    };
    let start = u32::try_from(s.start_bit).unwrap_or(u32::MAX);
    let len = u32::try_from(s.size).unwrap_or(u32::MAX);
    let signed = s.value_type == can_dbc::ValueType::Signed;
    let (min, max) = (numeric(&s.min), numeric(&s.max));
    let float = !matches!(
        dbc.extended_value_type_for_signal(id, &s.name),
        None | Some(can_dbc::SignalExtendedValueType::SignedOrUnsignedInteger)
    );
    SignalDef {
        name: s.name.clone(),
        layout: Layout::new(start, len, order, signed, s.factor, s.offset),
        range: (min != 0.0 || max != 0.0).then_some((min, max)),
        unit: s.unit.clone(),
        multiplexed: s.multiplexer_indicator != can_dbc::MultiplexIndicator::Plain,
        float,
        at,
    }
}

fn parse_error(file: &str, text: &str, e: &can_dbc::DbcError) -> DbcError {
    match e {
        can_dbc::DbcError::Pest(p) => {
            let (line, column) = match p.line_col {
                pest::error::LineColLocation::Pos(lc) => lc,
                pest::error::LineColLocation::Span(lc, _) => lc,
            };
            DbcError::Parse {
                file: file.to_string(),
                line,
                column,
                message: p.variant.message().into_owned(),
            }
        }
        other => DbcError::Parse {
            file: file.to_string(),
            line: line_at(text, text.len()),
            column: 1,
            message: other.to_string(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FELBRAKE: &str = include_str!("../felbrake.dbc");

    #[test]
    fn felbrake_s_own_dbc_with_its_attributes_and_lines() {
        let db = Database::parse("felbrake.dbc", FELBRAKE).unwrap();
        assert_eq!(db.messages.len(), 6);
        let w = db.message("WHEEL_SPEEDS").unwrap();
        assert_eq!((w.id, w.len, w.extended), (0x1A0, 8, false));
        assert_eq!((w.cycle_time_ms, w.e2e_data_id), (Some(10), Some(0x0101)));
        assert_eq!(w.at.to_string(), "felbrake.dbc:39");
        let fl = w.signal("WHEEL_SPEED_FL").unwrap();
        assert_eq!(fl.at.line, 42);
        assert_eq!((fl.range, fl.unit.as_str()), (Some((0.0, 81.9)), "km/h"));
        let l = fl.layout.unwrap();
        assert_eq!((l.len(), l.order(), l.factor), (13, ByteOrder::Intel, 0.01));
    }

    #[test]
    fn errors_name_the_file_and_line() {
        let bad = FELBRAKE.replace(" SG_ LEAD_VALID : 12|1@1+", " SG_ LEAD_VALID : 12|1@7+");
        let e = Database::parse("car.dbc", &bad).unwrap_err().to_string();
        assert!(e.starts_with("car.dbc:55:"), "{e}");
        let wide = FELBRAKE.replace("BO_ 416 WHEEL_SPEEDS: 8", "BO_ 416 WHEEL_SPEEDS: 64");
        let e = Database::parse("car.dbc", &wide).unwrap_err().to_string();
        assert!(
            e.contains("car.dbc:39: message WHEEL_SPEEDS is 64 bytes"),
            "{e}"
        );
        let mut db = Database::parse("a.dbc", FELBRAKE).unwrap();
        let e = db
            .merge(Database::parse("b.dbc", FELBRAKE).unwrap())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("b.dbc:39: message WHEEL_SPEEDS has identifier 0x1A0, as WHEEL_SPEEDS has at a.dbc:39"),
            "{e}"
        );
    }
}
