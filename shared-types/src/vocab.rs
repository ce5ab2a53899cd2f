//! The vocabulary enums' shared code: one macro writes each enum with its
//! wire code, snake_case name, `ALL`, `TryFrom<u32>`, `FromStr` and
//! `Display`, so [`crate::Sensor`], [`crate::Branch`], [`crate::SceneKind`]
//! and [`crate::ObjectClass`] differ only in what is theirs.
//!
//! ```
//! use ecofusion_types::{ObjectClass, SceneKind};
//! assert_eq!(SceneKind::try_from(1).unwrap(), SceneKind::Fog);
//! assert_eq!(ObjectClass::try_from(8).unwrap().name(), "group_of_pedestrians");
//! assert!(ObjectClass::try_from(0).is_err());
//! let e = "haze".parse::<SceneKind>().unwrap_err().to_string();
//! assert!(e.contains("city, fog, junction"), "{e}");
//! ```

/// Declares a vocabulary enum: `Variant = code => "name"` per value, in
/// code order; `code` and `name` label the errors of `TryFrom<u32>` and
/// `FromStr`.
macro_rules! vocabulary {
    (
        $(#[$meta:meta])*
        $vis:vis enum $ty:ident (code $code_kind:literal, name $name_kind:literal) {
            $( $(#[$vmeta:meta])* $variant:ident = $code:literal => $text:literal ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
        #[serde(rename_all = "snake_case")]
        #[repr(u32)]
        $vis enum $ty {
            $( $(#[$vmeta])* $variant = $code, )+
        }

        impl $ty {
            /// Every value, in code order.
            pub const ALL: [$ty; [$(stringify!($variant)),+].len()] = [$($ty::$variant),+];

            /// The snake_case name: in the wire's JSON, CLI flags, the
            /// manifest, service names and RADIATE's files.
            pub const fn name(self) -> &'static str {
                match self {
                    $( $ty::$variant => $text, )+
                }
            }

            /// The wire code (the discriminant).
            pub const fn code(self) -> u32 {
                self as u32
            }
        }

        impl TryFrom<u32> for $ty {
            type Error = $crate::UnknownCode;
            fn try_from(code: u32) -> Result<Self, Self::Error> {
                match code {
                    $( $code => Ok($ty::$variant), )+
                    _ => Err($crate::UnknownCode { kind: $code_kind, code }),
                }
            }
        }

        impl core::str::FromStr for $ty {
            type Err = $crate::UnknownName;
            fn from_str(s: &str) -> Result<Self, Self::Err> {
                $ty::ALL.into_iter().find(|x| x.name() == s).ok_or_else(|| $crate::UnknownName {
                    kind: $name_kind,
                    name: s.to_owned(),
                    expected: $ty::ALL.map($ty::name).join(", "),
                })
            }
        }

        impl core::fmt::Display for $ty {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}
