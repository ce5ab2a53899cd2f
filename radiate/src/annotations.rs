//! RADIATE `annotations/annotations.json`: a list of objects
//! `{"id": 1, "class_name": "car", "bboxes": [...]}`, one `bboxes` entry per
//! radar frame (frame `n` is entry `n - 1`), each `[]` (not annotated in that
//! frame) or `{"position": [x, y, w, h], "rotation": deg}` in radar pixels.

use super::ReadError;
use ecofusion_types::ObjectClass;
use serde::de::{self, Deserializer, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

/// A rotated BEV box as RADIATE stores it (see [`ecofusion_types::calib`]
/// for the convention).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BevBox {
    /// `[x, y, w, h]`, radar pixels, `(x, y)` the unrotated top-left corner.
    pub position: [f64; 4],
    /// Degrees.
    pub rotation: f64,
}

/// One annotated object track.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// RADIATE object id.
    pub id: u32,
    /// Class.
    pub class: ObjectClass,
    /// Per radar frame (entry `n - 1` for frame `n`): the box, or `None`.
    pub bboxes: Vec<Option<BevBox>>,
}

/// Parses the text of an annotations file. Unknown keys are ignored; a
/// `class_name` of `vehicle` (used by some RADIATE tools) reads as `car`.
pub fn parse_annotations(path: &Path, text: &str) -> Result<Vec<Track>, ReadError> {
    let raw: Vec<RawTrack> = serde_json::from_str(text).map_err(|e| ReadError::json(path, &e))?;
    Ok(raw
        .into_iter()
        .map(|t| Track { id: t.id, class: t.class_name.0, bboxes: t.bboxes.into_iter().map(|s| s.0).collect() })
        .collect())
}

/// Reads and parses an annotations file.
pub fn read_annotations(path: &Path) -> Result<Vec<Track>, ReadError> {
    let text = std::fs::read_to_string(path).map_err(|e| ReadError::io(path, e))?;
    parse_annotations(path, &text)
}

/// Writes tracks in RADIATE's exact layout (`[]` for an absent box).
pub fn annotations_to_json(tracks: &[Track]) -> String {
    /// One entry of a track's `bboxes`: RADIATE writes `[]` where the object
    /// is absent and the box where it is present, in one list.
    #[derive(Serialize)]
    #[serde(untagged)]
    enum OutBox {
        Absent([u8; 0]),
        Present { position: [f64; 4], rotation: f64 },
    }
    #[derive(Serialize)]
    struct Out {
        id: u32,
        class_name: &'static str,
        bboxes: Vec<OutBox>,
    }
    let out: Vec<Out> = tracks
        .iter()
        .map(|t| Out {
            id: t.id,
            class_name: t.class.name(),
            bboxes: t
                .bboxes
                .iter()
                .map(|b| match b {
                    None => OutBox::Absent([]),
                    Some(b) => OutBox::Present { position: b.position, rotation: b.rotation },
                })
                .collect(),
        })
        .collect();
    serde_json::to_string(&out).expect("serialising plain data cannot fail")
}

#[derive(Deserialize)]
struct RawTrack {
    id: u32,
    class_name: ClassName,
    bboxes: Vec<Slot>,
}

struct ClassName(ObjectClass);

impl<'de> Deserialize<'de> for ClassName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = ClassName;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a RADIATE class name")
            }
            fn visit_str<E: de::Error>(self, s: &str) -> Result<ClassName, E> {
                if s == "vehicle" {
                    return Ok(ClassName(ObjectClass::Car));
                }
                s.parse::<ObjectClass>().map(ClassName).map_err(E::custom)
            }
        }
        d.deserialize_str(V)
    }
}

struct Slot(Option<BevBox>);

impl<'de> Deserialize<'de> for Slot {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Slot;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("`[]` or `{\"position\": [x, y, w, h], \"rotation\": deg}`")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Slot, A::Error> {
                if seq.next_element::<de::IgnoredAny>()?.is_some() {
                    return Err(de::Error::custom("a bbox given as a list must be empty (`[]`)"));
                }
                Ok(Slot(None))
            }
            fn visit_unit<E: de::Error>(self) -> Result<Slot, E> {
                Ok(Slot(None))
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Slot, A::Error> {
                let mut position: Option<[f64; 4]> = None;
                let mut rotation: Option<f64> = None;
                while let Some(key) = map.next_key::<String>()? {
                    match key.as_str() {
                        "position" => position = Some(map.next_value()?),
                        "rotation" => rotation = Some(map.next_value()?),
                        _ => {
                            map.next_value::<de::IgnoredAny>()?;
                        }
                    }
                }
                let position = position.ok_or_else(|| de::Error::missing_field("position"))?;
                let rotation = rotation.ok_or_else(|| de::Error::missing_field("rotation"))?;
                if !position.iter().all(|v| v.is_finite()) || !rotation.is_finite() {
                    return Err(de::Error::custom("bbox values must be finite"));
                }
                if position[2] < 0.0 || position[3] < 0.0 {
                    return Err(de::Error::custom(format!("bbox width and height must be >= 0, got {position:?}")));
                }
                Ok(Slot(Some(BevBox { position, rotation })))
            }
        }
        d.deserialize_any(V)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_radiate_layout_and_round_trips() {
        let text = r#"[{"id": 4, "class_name": "bus", "bboxes": [[], {"position": [1.5, 2, 3, 4], "rotation": -7.25}]},
                      {"id": 5, "class_name": "vehicle", "bboxes": [], "extra": 1}]"#;
        let p = Path::new("a/annotations.json");
        let t = parse_annotations(p, text).unwrap();
        assert_eq!(t[0].class, ObjectClass::Bus);
        assert_eq!(t[0].bboxes[0], None);
        assert_eq!(t[0].bboxes[1], Some(BevBox { position: [1.5, 2.0, 3.0, 4.0], rotation: -7.25 }));
        assert_eq!(t[1].class, ObjectClass::Car);
        let again = parse_annotations(p, &annotations_to_json(&t)).unwrap();
        assert_eq!(again, t);
    }

    #[test]
    fn errors_name_line_and_column() {
        let p = Path::new("a/annotations.json");
        let text =
            "[\n{\"id\": 1, \"class_name\": \"car\", \"bboxes\": [\n  {\"position\": [1, 2, 3], \"rotation\": 0}]}]";
        let e = parse_annotations(p, text).unwrap_err();
        assert_eq!(e.line_number(), Some(3), "{e}");
        let e = parse_annotations(p, "[{\"id\": 1, \"class_name\": \"tram\", \"bboxes\": []}]").unwrap_err();
        assert!(e.to_string().contains("tram") && e.to_string().starts_with("a/annotations.json:1:"), "{e}");
        let e = parse_annotations(p, "[{\"id\": 1, \"class_name\": \"car\", \"bboxes\": [[1]]}]").unwrap_err();
        assert!(e.to_string().contains("must be empty"), "{e}");
        let e = parse_annotations(p, "[{\"id\": 1,").unwrap_err();
        assert_eq!(e.line_number(), Some(1));
    }
}
