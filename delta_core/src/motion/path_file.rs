//! The waypoint path file (`supervisor run --path FILE`, `[motion] path`).
//!
//! CSV, UTF-8, one point per line, in the world frame of MODEL.md (origin at the centre of
//! the base, z up, the plate below the base: z < 0), metres and seconds:
//!
//! ```text
//! # a square below the work area's centre (a comment: '#' to the end of the line)
//! x_m,y_m,z_m,dwell_s
//! -0.05,-0.05,-0.45,0.2
//!  0.05,-0.05,-0.45,0
//!  0.05, 0.05,-0.45     <- not allowed: every line has every column of the header
//! ```
//!
//! - The first line that is not blank or a comment is the header: the columns `x_m`, `y_m`,
//!   `z_m` (each once, any order) and optionally `dwell_s` (the time at rest at the point
//!   once there, s; 0 when the column is absent). Any other name is an error.
//! - Every other non-blank line is a point: as many comma-separated numbers as the header
//!   has columns (spaces around them are ignored).
//! - `#` starts a comment, anywhere on a line; blank lines are ignored; a UTF-8 byte-order
//!   mark at the start is skipped (spreadsheets write one).
//! - At least 2 and at most [`MAX_WAYPOINTS`] points; every number finite; a dwell from 0 to
//!   [`crate::config::MAX_DWELL_S`]; no point repeating the one before it (closer than
//!   [`crate::config::MIN_SEGMENT_M`]): the rules of [`crate::config::check_waypoints`].
//!
//! Every error names the line (1-based, as an editor counts them) and, where it is about one
//! field, the column (1-based) and its name. Parsing needs no robot (a fuzz target drives
//! it: `fuzz/fuzz_targets/motion_path.rs`); [`PathFile::check_workspace`] then checks that
//! every point is inside the workspace of the robot, naming the line and the point.

use thiserror::Error;

use crate::config::{
    MAX_DWELL_S, MAX_WAYPOINTS, MIN_SEGMENT_M, Waypoint, WaypointIssue, check_waypoint, repeats,
};
use crate::kinematics::{DeltaKinematics, KinematicsError};
use crate::params::RobotParams;

/// The columns a path file may have, in the order of [`Waypoint`]'s fields.
pub const COLUMNS: [&str; 4] = ["x_m", "y_m", "z_m", "dwell_s"];

/// Longest piece of the file quoted in a message, characters.
const QUOTE_MAX_CHARS: usize = 40;

/// Why a path file is refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PathFileError {
    /// Nothing but blank lines and comments.
    #[error(
        "the path file is empty: its first line must be the header x_m,y_m,z_m (and \
         optionally dwell_s)"
    )]
    Empty,
    /// The first line is a point, not a header.
    #[error(
        "line {line}: missing header: the first line must name the columns x_m,y_m,z_m (and \
         optionally dwell_s), got {text:?}"
    )]
    MissingHeader {
        /// 1-based line.
        line: usize,
        /// The line (shortened).
        text: String,
    },
    /// A header column that is not one of [`COLUMNS`].
    #[error(
        "line {line}, column {column}: unknown column {name:?} (the columns are x_m, y_m, z_m \
         and optionally dwell_s)"
    )]
    UnknownColumn {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// Its name (shortened).
        name: String,
    },
    /// A header column given twice.
    #[error("line {line}, column {column}: the column {name} is given twice")]
    DuplicateColumn {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// Its name.
        name: &'static str,
    },
    /// A required column is not in the header.
    #[error("line {line}: the header has no column {name} (it needs x_m, y_m and z_m)")]
    MissingColumn {
        /// 1-based line.
        line: usize,
        /// The missing column.
        name: &'static str,
    },
    /// A line with another number of fields than the header.
    #[error("line {line}: malformed: {fields} fields, the header has {expected}")]
    FieldCount {
        /// 1-based line.
        line: usize,
        /// Fields on the line.
        fields: usize,
        /// Columns of the header.
        expected: usize,
    },
    /// A field that is not a number.
    #[error("line {line}, column {column} ({name}): malformed: not a number: {text:?}")]
    NotANumber {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// The column's name.
        name: &'static str,
        /// The field (shortened).
        text: String,
    },
    /// NaN or an infinity (or a number too large for an `f64`).
    #[error("line {line}, column {column} ({name}): {text:?} is not a finite number")]
    NonFinite {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// The column's name.
        name: &'static str,
        /// The field (shortened).
        text: String,
    },
    /// A dwell below 0 or above [`MAX_DWELL_S`].
    #[error(
        "line {line}, column {column} (dwell_s): the dwell must be 0 to {MAX_DWELL_S} s, got {value}"
    )]
    BadDwell {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// The dwell, s.
        value: f64,
    },
    /// More than [`MAX_WAYPOINTS`] points.
    #[error("line {line}: too many points: a path has at most {MAX_WAYPOINTS}")]
    TooMany {
        /// 1-based line of the first point too many.
        line: usize,
    },
    /// A point repeating the one before it.
    #[error(
        "line {line}: the point repeats the one on line {previous_line} (closer than \
         {MIN_SEGMENT_M} m): two consecutive points must differ"
    )]
    Repeated {
        /// 1-based line.
        line: usize,
        /// 1-based line of the point before.
        previous_line: usize,
    },
    /// Fewer than two points.
    #[error("the path has {count} point(s): it needs at least two")]
    TooFew {
        /// How many.
        count: usize,
    },
    /// A point outside the workspace ([`PathFile::check_workspace`]).
    #[error("line {line}: the point ({}, {}, {}) m is outside the workspace: {reason}", x_m[0], x_m[1], x_m[2])]
    OutsideWorkspace {
        /// 1-based line.
        line: usize,
        /// The point, m.
        x_m: [f64; 3],
        /// What the inverse kinematics said.
        reason: KinematicsError,
    },
}

/// A parsed path file: its points and the line each came from.
#[derive(Debug, Clone, PartialEq)]
pub struct PathFile {
    /// The points, in order.
    pub waypoints: Vec<Waypoint>,
    /// The 1-based line of each point.
    pub lines: Vec<usize>,
}

/// `s`, at most [`QUOTE_MAX_CHARS`] characters of it.
fn quote(s: &str) -> String {
    match s.char_indices().nth(QUOTE_MAX_CHARS) {
        Some((i, _)) => format!("{}...", &s[..i]),
        None => s.to_owned(),
    }
}

/// The line without its comment, trimmed.
fn content(line: &str) -> &str {
    line.split('#').next().unwrap_or("").trim()
}

/// The header: for each column of the file, the index of its field in [`COLUMNS`].
fn header(line_no: usize, text: &str) -> Result<Vec<usize>, PathFileError> {
    let fields: Vec<&str> = text.split(',').map(str::trim).collect();
    if fields.iter().all(|f| f.parse::<f64>().is_ok()) {
        return Err(PathFileError::MissingHeader {
            line: line_no,
            text: quote(text),
        });
    }
    let mut order = Vec::with_capacity(fields.len());
    for (c, name) in fields.iter().enumerate() {
        let Some(idx) = COLUMNS.iter().position(|k| k == name) else {
            return Err(PathFileError::UnknownColumn {
                line: line_no,
                column: c + 1,
                name: quote(name),
            });
        };
        if order.contains(&idx) {
            return Err(PathFileError::DuplicateColumn {
                line: line_no,
                column: c + 1,
                name: COLUMNS[idx],
            });
        }
        order.push(idx);
    }
    for (idx, name) in COLUMNS.iter().enumerate().take(3) {
        if !order.contains(&idx) {
            return Err(PathFileError::MissingColumn {
                line: line_no,
                name,
            });
        }
    }
    Ok(order)
}

/// Parses the text of a path file (no workspace check: [`PathFile::check_workspace`]).
pub fn parse(text: &str) -> Result<PathFile, PathFileError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut columns: Option<Vec<usize>> = None;
    let mut out = PathFile {
        waypoints: Vec::new(),
        lines: Vec::new(),
    };
    for (i, raw) in text.split('\n').enumerate() {
        let line = i + 1;
        let body = content(raw);
        if body.is_empty() {
            continue;
        }
        let Some(cols) = &columns else {
            columns = Some(header(line, body)?);
            continue;
        };
        let fields: Vec<&str> = body.split(',').map(str::trim).collect();
        if fields.len() != cols.len() {
            return Err(PathFileError::FieldCount {
                line,
                fields: fields.len(),
                expected: cols.len(),
            });
        }
        if out.waypoints.len() == MAX_WAYPOINTS {
            return Err(PathFileError::TooMany { line });
        }
        let mut values = [0.0; 4];
        for (c, (field, &idx)) in fields.iter().zip(cols).enumerate() {
            let name = COLUMNS[idx];
            let v: f64 = field.parse().map_err(|_| PathFileError::NotANumber {
                line,
                column: c + 1,
                name,
                text: quote(field),
            })?;
            if !v.is_finite() {
                return Err(PathFileError::NonFinite {
                    line,
                    column: c + 1,
                    name,
                    text: quote(field),
                });
            }
            values[idx] = v;
        }
        let w = Waypoint {
            x_m: values[0],
            y_m: values[1],
            z_m: values[2],
            dwell_s: values[3],
        };
        let index = out.waypoints.len();
        if let Err(WaypointIssue::BadDwell { value, .. }) = check_waypoint(index, &w) {
            let column = cols.iter().position(|&k| k == 3).map_or(0, |c| c + 1);
            return Err(PathFileError::BadDwell {
                line,
                column,
                value,
            });
        }
        if let (Some(prev), Some(&previous_line)) = (out.waypoints.last(), out.lines.last())
            && repeats(prev, &w)
        {
            return Err(PathFileError::Repeated {
                line,
                previous_line,
            });
        }
        out.waypoints.push(w);
        out.lines.push(line);
    }
    if columns.is_none() {
        return Err(PathFileError::Empty);
    }
    if out.waypoints.len() < 2 {
        return Err(PathFileError::TooFew {
            count: out.waypoints.len(),
        });
    }
    Ok(out)
}

impl PathFile {
    /// Checks that every point is inside the workspace of `robot` (its inverse kinematics
    /// exists); the error names the first point outside, its line and what the inverse
    /// kinematics said. (Whether the path between the points, and its speeds and torques,
    /// are feasible is the feasibility check's, after planning.)
    pub fn check_workspace(&self, robot: &RobotParams) -> Result<(), PathFileError> {
        let kin = DeltaKinematics::new(robot);
        for (w, &line) in self.waypoints.iter().zip(&self.lines) {
            let x_m = w.position_m();
            kin.inverse(&x_m.into())
                .map_err(|reason| PathFileError::OutsideWorkspace { line, x_m, reason })?;
        }
        Ok(())
    }
}

/// [`parse`], then [`PathFile::check_workspace`]: what `--path FILE` does with the text.
pub fn parse_and_check(text: &str, robot: &RobotParams) -> Result<PathFile, PathFileError> {
    let file = parse(text)?;
    file.check_workspace(robot)?;
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn err(text: &str) -> PathFileError {
        parse(text).unwrap_err()
    }

    #[test]
    fn when_the_file_is_well_formed_expect_the_points_and_their_lines() {
        let text = "\u{feff}# a path\n\nx_m, y_m ,z_m,dwell_s\n0,0,-0.4,0.5 # start\n\r\n\
                    0.1,0,-0.4,0\r\n  0.1 ,0.1, -0.45, 0.25\n";
        let sut = parse(text).unwrap();
        assert_eq!(sut.lines, vec![4, 6, 7]);
        assert_eq!(
            sut.waypoints[2],
            Waypoint {
                x_m: 0.1,
                y_m: 0.1,
                z_m: -0.45,
                dwell_s: 0.25
            }
        );
        sut.check_workspace(&RobotParams::paper()).unwrap();
    }

    #[test]
    fn when_the_columns_are_reordered_or_dwell_is_absent_expect_them_mapped() {
        let sut = parse("z_m,dwell_s,x_m,y_m\n-0.4,1,0,0\n-0.45,0,0.1,0.2\n").unwrap();
        assert_eq!(sut.waypoints[1].position_m(), [0.1, 0.2, -0.45]);
        assert_eq!(sut.waypoints[0].dwell_s, 1.0);
        let sut = parse("x_m,y_m,z_m\n0,0,-0.4\n0.1,0,-0.4\n").unwrap();
        assert!(sut.waypoints.iter().all(|w| w.dwell_s == 0.0));
    }

    #[test]
    fn when_a_line_has_too_few_fields_expect_malformed_naming_the_line() {
        let e = err("x_m,y_m,z_m\n0,0,-0.4\n0.1,0\n");
        assert_eq!(
            e,
            PathFileError::FieldCount {
                line: 3,
                fields: 2,
                expected: 3
            }
        );
        assert!(e.to_string().starts_with("line 3: malformed"), "{e}");
    }

    #[test]
    fn when_a_field_is_not_a_number_expect_malformed_naming_line_and_column() {
        let e = err("x_m,y_m,z_m\n0,0,-0.4\n0.1,abc,-0.4\n");
        assert!(matches!(
            e,
            PathFileError::NotANumber {
                line: 3,
                column: 2,
                name: "y_m",
                ..
            }
        ));
        assert!(e.to_string().contains("line 3, column 2 (y_m)"), "{e}");
        assert!(matches!(
            err("x_m,y_m,z_m\n0,,-0.4\n"),
            PathFileError::NotANumber {
                line: 2,
                column: 2,
                ..
            }
        ));
    }

    #[test]
    fn when_a_number_is_nan_or_infinite_expect_error_naming_line_and_column() {
        for (field, column) in [("nan", 1), ("inf", 2), ("-infinity", 3), ("1e400", 3)] {
            let mut f = ["0.1", "0", "-0.4"];
            f[column - 1] = field;
            let text = format!("x_m,y_m,z_m\n0,0,-0.4\n{}\n", f.join(","));
            let e = err(&text);
            assert!(
                matches!(e, PathFileError::NonFinite { line: 3, column: c, .. } if c == column),
                "{field}: {e}"
            );
        }
    }

    #[test]
    fn when_fewer_than_two_points_expect_error() {
        assert_eq!(
            err("x_m,y_m,z_m\n0,0,-0.4\n"),
            PathFileError::TooFew { count: 1 }
        );
        assert_eq!(
            err("x_m,y_m,z_m\n# none\n"),
            PathFileError::TooFew { count: 0 }
        );
    }

    #[test]
    fn when_two_consecutive_points_are_the_same_expect_error_naming_both_lines() {
        let e = err("x_m,y_m,z_m\n0,0,-0.4\n0.1,0,-0.4\n# here\n0.1,0,-0.4\n");
        assert_eq!(
            e,
            PathFileError::Repeated {
                line: 5,
                previous_line: 3
            }
        );
        // The same point again after another one is a path back: allowed.
        parse("x_m,y_m,z_m\n0,0,-0.4\n0.1,0,-0.4\n0,0,-0.4\n").unwrap();
    }

    #[test]
    fn when_more_points_than_the_bound_expect_error_at_the_first_too_many() {
        let mut text = String::from("x_m,y_m,z_m\n");
        for i in 0..=MAX_WAYPOINTS {
            text.push_str(&format!("{},0,-0.4\n", i as f64 * 1e-5));
        }
        assert_eq!(
            err(&text),
            PathFileError::TooMany {
                line: MAX_WAYPOINTS + 2
            }
        );
        let at_bound: String = text
            .lines()
            .take(MAX_WAYPOINTS + 1)
            .collect::<Vec<_>>()
            .join("\n");
        assert_eq!(parse(&at_bound).unwrap().waypoints.len(), MAX_WAYPOINTS);
    }

    #[test]
    fn when_the_header_is_missing_expect_error() {
        assert!(matches!(
            err("# points only\n0,0,-0.4\n0.1,0,-0.4\n"),
            PathFileError::MissingHeader { line: 2, .. }
        ));
        assert_eq!(err(""), PathFileError::Empty);
        assert_eq!(err("# nothing\n\n   \n"), PathFileError::Empty);
    }

    #[test]
    fn when_a_column_is_unknown_missing_or_twice_expect_error_naming_it() {
        let e = err("x_m,y_m,z_m,speed\n0,0,-0.4,1\n");
        assert_eq!(
            e,
            PathFileError::UnknownColumn {
                line: 1,
                column: 4,
                name: "speed".into()
            }
        );
        assert!(e.to_string().contains("\"speed\""), "{e}");
        assert_eq!(
            err("x_m,z_m\n0,-0.4\n"),
            PathFileError::MissingColumn {
                line: 1,
                name: "y_m"
            }
        );
        assert_eq!(
            err("x_m,y_m,x_m,z_m\n"),
            PathFileError::DuplicateColumn {
                line: 1,
                column: 3,
                name: "x_m"
            }
        );
        assert!(matches!(
            err("X_M,y_m,z_m\n0,0,-0.4\n"),
            PathFileError::UnknownColumn { column: 1, .. }
        ));
    }

    #[test]
    fn when_a_dwell_is_negative_or_too_long_expect_error_naming_line_and_column() {
        assert_eq!(
            err("dwell_s,x_m,y_m,z_m\n0,0,0,-0.4\n-0.5,0.1,0,-0.4\n"),
            PathFileError::BadDwell {
                line: 3,
                column: 1,
                value: -0.5
            }
        );
        assert!(matches!(
            err("x_m,y_m,z_m,dwell_s\n0,0,-0.4,1e6\n"),
            PathFileError::BadDwell {
                line: 2,
                column: 4,
                ..
            }
        ));
    }

    #[test]
    fn when_a_point_is_outside_the_workspace_expect_error_naming_line_and_point() {
        let robot = RobotParams::paper();
        let e = parse_and_check("x_m,y_m,z_m\n0,0,-0.4\n\n0.8,0,-0.4\n", &robot).unwrap_err();
        assert!(
            matches!(
                e,
                PathFileError::OutsideWorkspace {
                    line: 4,
                    x_m: [0.8, 0.0, -0.4],
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("(0.8, 0, -0.4)"), "{e}");
        // Above the base: the other assembly mode.
        assert!(parse_and_check("x_m,y_m,z_m\n0,0,-0.4\n0,0,0.1\n", &robot).is_err());
    }

    #[test]
    fn when_a_quoted_field_is_long_expect_it_shortened() {
        let long = "y".repeat(500);
        let e = err(&format!("x_m,y_m,z_m\n0,{long},-0.4\n"));
        assert!(e.to_string().len() < 200, "{e}");
    }

    #[test]
    fn when_the_rules_match_the_configurations_expect_the_same_verdict() {
        // The parser and `check_waypoints` (the configuration's) agree on what they accept.
        let text = "x_m,y_m,z_m,dwell_s\n0,0,-0.4,0\n0.1,0,-0.4,600\n";
        let sut = parse(text).unwrap();
        crate::config::check_waypoints(&sut.waypoints).unwrap();
    }

    proptest! {
        #[test]
        fn when_points_are_written_as_csv_expect_them_read_back_bit_for_bit(
            pts in proptest::collection::vec(
                (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..0.0, 0.0f64..MAX_DWELL_S), 2..50),
        ) {
            let points: Vec<Waypoint> = pts
                .iter()
                .map(|&(x_m, y_m, z_m, dwell_s)| Waypoint { x_m, y_m, z_m, dwell_s })
                .collect();
            prop_assume!(crate::config::check_waypoints(&points).is_ok());
            let mut text = String::from("x_m,y_m,z_m,dwell_s\n");
            for w in &points {
                text.push_str(&format!("{},{},{},{}\n", w.x_m, w.y_m, w.z_m, w.dwell_s));
            }
            let sut = parse(&text).unwrap();
            prop_assert_eq!(sut.waypoints, points);
        }

        #[test]
        fn when_any_text_is_parsed_expect_a_path_or_an_error_naming_its_line(
            text in "[0-9xyzdwelms_,.#e+\\- \n]{0,300}",
        ) {
            match parse(&text) {
                Ok(p) => {
                    prop_assert!(p.waypoints.len() >= 2);
                    prop_assert!(crate::config::check_waypoints(&p.waypoints).is_ok());
                }
                Err(PathFileError::Empty | PathFileError::TooFew { .. }) => {}
                Err(e) => prop_assert!(e.to_string().starts_with("line "), "{}", e),
            }
        }
    }
}
