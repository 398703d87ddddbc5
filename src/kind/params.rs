//! Typed stage params declared once with [`params!`](crate::params): the
//! struct, its defaults, its docs, its type names for `don stages` and the
//! per-field type checks of the parser all come from that declaration.

use serde::Serialize;
use serde::de::DeserializeOwned;
use std::collections::BTreeMap;

/// One declared param, as the parser and `don stages` see it.
#[derive(Debug, Clone)]
pub struct ParamField {
    pub name: &'static str,
    pub ty: String,
    pub doc: &'static str,
    pub default: serde_json::Value,
    /// Deserializes a JSON value as the field's type; the error says why not.
    pub check: fn(&serde_json::Value) -> Result<(), String>,
    /// The documented range of every number in the value (`#[range(MIN, MAX)]`).
    pub range: Option<ParamRange>,
    /// Whether its value enters the stage key even at its default. A param
    /// declared `#[added_in(VERSION)]` after artifacts were keyed does not:
    /// at its default it is left out of the canonical params, so those
    /// artifacts keep their keys (set, it enters as any other).
    pub keyed_at_default: bool,
}

/// Inclusive bounds on a param's numbers: the param itself, each element
/// of an array or tuple, each value of a table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamRange {
    pub min: f64,
    pub max: f64,
}

impl ParamRange {
    /// The first number of `v` outside the range, if any.
    pub fn violation(&self, v: &serde_json::Value) -> Option<f64> {
        use serde_json::Value;
        match v {
            Value::Number(n) => n.as_f64().filter(|x| !(self.min..=self.max).contains(x)),
            Value::Array(items) => items.iter().find_map(|x| self.violation(x)),
            Value::Object(map) => map.values().find_map(|x| self.violation(x)),
            _ => None,
        }
    }
}

impl std::fmt::Display for ParamRange {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(f, "{}..={}", self.min, self.max)
    }
}

/// A whole-params problem, pinned on a field when there is one.
#[derive(Debug, Clone)]
pub struct ParamError {
    pub field: Option<&'static str>,
    pub message: String,
}

impl ParamError {
    pub fn on(field: &'static str, message: impl Into<String>) -> Self {
        ParamError { field: Some(field), message: message.into() }
    }
}

/// Implemented by [`params!`](crate::params).
pub trait ParamFields {
    fn fields() -> Vec<ParamField>;
}

/// A kind's params: the generated fields plus checks across them.
pub trait Params: ParamFields + Serialize + DeserializeOwned + Default {
    fn validate(&self) -> Result<(), ParamError> {
        Ok(())
    }
}

pub fn check_as<T: DeserializeOwned>(v: &serde_json::Value) -> Result<(), String> {
    serde_json::from_value::<T>(v.clone()).map(|_| ()).map_err(|e| e.to_string())
}

pub(crate) fn validate_as<P: Params>(v: &serde_json::Value) -> Result<(), ParamError> {
    let p: P = serde_json::from_value(v.clone())
        .map_err(|e| ParamError { field: None, message: e.to_string() })?;
    p.validate()
}

/// The type as people read it in `don stages` and in errors.
pub trait ParamType {
    fn type_name() -> String;
}

macro_rules! named {
    ($($t:ty => $n:expr),* $(,)?) => { $(impl ParamType for $t { fn type_name() -> String { $n.into() } })* };
}
named!(u8 => "integer ≥ 0", u16 => "integer ≥ 0", u32 => "integer ≥ 0", u64 => "integer ≥ 0", usize => "integer ≥ 0",
       i32 => "integer", i64 => "integer", f32 => "number", f64 => "number", bool => "boolean", String => "string");

/// The declared vocabulary (`don_vocab`): a param of one of these types is
/// checked by its parse, so its names live in one place.
macro_rules! words {
    ($($t:ty),* $(,)?) => {$(
        impl ParamType for $t {
            fn type_name() -> String {
                <$t as don_vocab::Word>::WHAT.into()
            }
        }
        impl<T: ParamType> ParamType for BTreeMap<$t, T> {
            fn type_name() -> String {
                format!("table of {} by {}", T::type_name(), <$t as don_vocab::Word>::WHAT)
            }
        }
    )*};
}
words!(
    don_vocab::Comparison,
    don_vocab::Object,
    don_vocab::ObjectClass,
    don_vocab::Backbone,
    don_vocab::Device,
    don_vocab::EvalMode,
    don_vocab::Keypoint,
    don_vocab::LogLayout,
    don_vocab::MatchFusion,
    don_vocab::NonMatchCombine,
    don_vocab::NonMatchRegion,
    don_vocab::PoseFormat,
    don_vocab::Precision,
    don_vocab::Preset,
    don_vocab::SecondLook,
    don_vocab::Variation,
    don_vocab::VariationSplit
);

impl<T: ParamType> ParamType for Vec<T> {
    fn type_name() -> String {
        format!("array of {}", T::type_name())
    }
}
impl<T: ParamType> ParamType for Option<T> {
    fn type_name() -> String {
        format!("{} (optional)", T::type_name())
    }
}
impl<T: ParamType> ParamType for BTreeMap<String, T> {
    fn type_name() -> String {
        format!("table of {}", T::type_name())
    }
}
impl<T: ParamType, const N: usize> ParamType for [T; N] {
    fn type_name() -> String {
        format!("[{}]", vec![T::type_name(); N].join(", "))
    }
}
impl<A: ParamType, B: ParamType> ParamType for (A, B) {
    fn type_name() -> String {
        format!("[{}, {}]", A::type_name(), B::type_name())
    }
}

/// Declare a kind's params once: struct, defaults, docs, and field checks.
/// `#[range(MIN, MAX)]` (after the docs) bounds every number of a field,
/// inclusive; the parser refuses a value outside it with its location, and
/// `don stages` shows it.
///
/// ```
/// don::params! {
///     /// Params of an example kind.
///     pub struct ExampleParams {
///         /// Adam's learning rate.
///         #[range(1e-8, 1.0)]
///         pub learning_rate: f64 = 1e-4,
///         /// Steps of training.
///         pub steps: u32 = 1500,
///     }
/// }
/// impl don::kind::Params for ExampleParams {}
/// use don::kind::ParamFields;
/// let p = ExampleParams::default();
/// assert_eq!(p.steps, 1500);
/// let lr = &ExampleParams::fields()[0];
/// assert_eq!(lr.range.unwrap().violation(&serde_json::json!(2.0)), Some(2.0));
/// ```
#[macro_export]
macro_rules! params {
    (
        $(#[$smeta:meta])*
        pub struct $name:ident {
            $(
                $(#[doc = $doc:literal])*
                $(#[range($min:expr, $max:expr)])?
                $(#[added_in($version:literal)])?
                pub $field:ident : $ty:ty = $default:expr
            ),* $(,)?
        }
    ) => {
        $(#[$smeta])*
        #[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct $name {
            $( $(#[doc = $doc])* pub $field: $ty, )*
        }
        impl Default for $name {
            fn default() -> Self {
                Self { $( $field: $default, )* }
            }
        }
        impl $crate::kind::ParamFields for $name {
            fn fields() -> Vec<$crate::kind::ParamField> {
                let defaults = Self::default();
                vec![$(
                    $crate::kind::ParamField {
                        name: stringify!($field),
                        ty: <$ty as $crate::kind::ParamType>::type_name(),
                        doc: concat!($($doc, " "),*).trim_ascii(),
                        default: serde_json::to_value(&defaults.$field).expect("param default serializes"),
                        check: $crate::kind::check_as::<$ty>,
                        range: $crate::__param_range!($($min, $max)?),
                        keyed_at_default: $crate::__param_keyed_at_default!($($version)?),
                    }
                ),*]
            }
        }
    };
}

/// `params!`'s `#[added_in(VERSION)]`: the version is the kind's when the
/// param came; only its presence counts.
#[doc(hidden)]
#[macro_export]
macro_rules! __param_keyed_at_default {
    () => {
        true
    };
    ($version:literal) => {
        false
    };
}

/// `params!`'s optional range.
#[doc(hidden)]
#[macro_export]
macro_rules! __param_range {
    () => {
        None
    };
    ($min:expr, $max:expr) => {
        Some($crate::kind::ParamRange { min: $min as f64, max: $max as f64 })
    };
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    crate::params! {
        pub struct Grown {
            /// There from the start.
            pub first: u64 = 1,
            /// Came with version 2.
            #[added_in(2)]
            pub later: Option<f64> = None,
        }
    }
    impl super::Params for Grown {}

    #[test]
    fn a_param_added_later_enters_the_key_only_when_it_is_not_its_default() {
        let def = crate::kind::KindDef::new::<Grown>("test.grown", 2, "", &[]);
        let mut given = serde_json::Map::new();
        assert_eq!(
            def.canonical_params(&given),
            json!({ "first": 1 }),
            "the keys of artifacts before it stay"
        );
        given.insert("later".into(), json!(null));
        assert_eq!(
            def.canonical_params(&given),
            json!({ "first": 1 }),
            "set to its default, it is as unset"
        );
        given.insert("later".into(), json!(0.25));
        assert_eq!(def.canonical_params(&given), json!({ "first": 1, "later": 0.25 }));
        let typed: Grown = serde_json::from_value(json!({ "first": 1 })).unwrap();
        assert_eq!(typed.later, None, "the worker reads it back at its default");
    }
}
