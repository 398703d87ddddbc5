//! The word types. Each is declared once with `words!`: its variants, each
//! variant's name and doc; everything else (serde, parse, order) follows.

use crate::Word;
use std::collections::BTreeMap;

macro_rules! words {
    ($(
        $(#[doc = $tdoc:literal])*
        pub enum $t:ident: $what:literal, $plural:literal {
            $( $(#[doc = $doc:literal])* $v:ident = $name:literal ),* $(,)?
        }
    )*) => {$(
        $(#[doc = $tdoc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $t {
            $( $(#[doc = $doc])* $v, )*
        }
        impl $t {
            /// Every value, in the order the docs list them.
            pub const ALL: &'static [Self] = &[$($t::$v),*];
            /// The declared name.
            pub const fn name(self) -> &'static str {
                match self { $($t::$v => $name,)* }
            }
        }
        impl Word for $t {
            const WHAT: &'static str = $what;
            const PLURAL: &'static str = $plural;
            const ALL: &'static [Self] = $t::ALL;
            fn name(self) -> &'static str {
                $t::name(self)
            }
        }
        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
        impl std::str::FromStr for $t {
            type Err = crate::UnknownWord;
            fn from_str(s: &str) -> Result<Self, Self::Err> {
                <$t as Word>::parse(s)
            }
        }
        // Ordered by name, so maps keyed by words serialise like maps keyed by strings.
        impl Ord for $t {
            fn cmp(&self, other: &Self) -> std::cmp::Ordering {
                self.name().cmp(other.name())
            }
        }
        impl PartialOrd for $t {
            fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
                Some(self.cmp(other))
            }
        }
        impl serde::Serialize for $t {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.name())
            }
        }
        impl<'de> serde::Deserialize<'de> for $t {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = std::borrow::Cow::<'de, str>::deserialize(d)?;
                <$t as Word>::parse(&s).map_err(serde::de::Error::custom)
            }
        }
    )*};
}

words! {
    /// The image comparison types of the paper (§3.2–3.3) and the authors' loader.
    pub enum Comparison: "comparison type", "comparison types" {
        /// Two views of one single-object scene: matches through the reconstruction.
        SingleObjectWithinScene = "single_object_within_scene",
        /// The same object in two scenes: no true matches (the authors' blind pairs).
        SingleObjectAcrossScene = "single_object_across_scene",
        /// Two single-object scenes of different objects: every pixel pair a non-match.
        DifferentObject = "different_object",
        /// Two views of one scene holding several objects.
        MultiObjectWithinScene = "multi_object_within_scene",
        /// A single-object pair with another object's masked views pasted on top.
        SyntheticMultiObject = "synthetic_multi_object",
    }

    /// The objects of the simulated library (`don-sim` builds exactly these).
    pub enum Object: "object", "objects" {
        Caterpillar = "caterpillar",
        CerealBox = "cereal_box",
        Hat0 = "hat_0",
        Hat1 = "hat_1",
        Hat2 = "hat_2",
        Hat3 = "hat_3",
        Hat4 = "hat_4",
        Hat5 = "hat_5",
        Mug0 = "mug_0",
        Mug1 = "mug_1",
        Mug2 = "mug_2",
        Mug3 = "mug_3",
        Mug4 = "mug_4",
        Mug5 = "mug_5",
        PlainBlock = "plain_block",
        Shoe0 = "shoe_0",
        Shoe1 = "shoe_1",
        Shoe2 = "shoe_2",
        Shoe3 = "shoe_3",
        Shoe4 = "shoe_4",
        Shoe5 = "shoe_5",
    }

    /// The classes of the library's objects (the paper's class-general training).
    pub enum ObjectClass: "object class", "object classes" {
        /// A non-rigid plush.
        Caterpillar = "caterpillar",
        /// A richly textured box.
        Box = "box",
        Hat = "hat",
        /// A low-texture block.
        Lowtex = "lowtex",
        Mug = "mug",
        Shoe = "shoe",
    }

    /// The descriptor network's backbone as declared.
    pub enum Backbone: "backbone", "backbones" {
        /// ResNet-34, the paper's.
        Resnet34 = "resnet34",
        Resnet18 = "resnet18",
        /// A light FCN (tests, CPUs).
        Small = "small",
        /// A small U-Net of residual blocks with skips (training from scratch on a CPU).
        Unet = "unet",
        /// The U-Net with a context module at its deepest level (dilated convolutions: a receptive field of the whole image).
        UnetContext = "unet-context",
    }

    /// Where libtorch runs.
    pub enum Device: "device", "devices" {
        /// CUDA when available, else the CPU.
        Auto = "auto",
        Cpu = "cpu",
        /// CUDA; an error when there is none.
        Cuda = "cuda",
    }

    /// The dtype the descriptor network computes in while it trains.
    pub enum Precision: "precision", "precisions" {
        /// Float32 throughout.
        Float32 = "float32",
        /// Activations and convolutions in bfloat16 (the CPU's AVX512_BF16 or AMX units), float32 master weights, gradients, optimiser and loss.
        Bf16 = "bf16",
    }

    /// How much the world changes between scenes (`collect`).
    pub enum Variation: "variation", "variations" {
        /// As between days in a lab: table cover, things at the table's edges, lights, exposure and white balance drawn per scene.
        Lab = "lab",
        /// Collect v1's constant world.
        None = "none",
    }

    /// Which catalogue entries a scene's variation draws from.
    pub enum VariationSplit: "variation split", "variation splits" {
        /// Training entries below scene index 1000, held-out ones from it on.
        Auto = "auto",
        Train = "train",
        Heldout = "heldout",
    }

    /// How a recorded RGBD log lies on disk (`import`).
    pub enum LogLayout: "log layout", "log layouts" {
        /// The authors' (pytorch-dense-correspondence): `processed/images/NNNNNN_rgb.png`, `NNNNNN_depth.png` (mm), `pose_data.yaml`, `camera_info.yaml`.
        Authors = "authors",
        /// A plain folder: RGB and depth PNGs in two folders (same file names), a poses file, an intrinsics file, a declared depth scale.
        Folder = "folder",
    }

    /// The lines of a plain folder's poses file (`import`), one per frame in file-name order.
    pub enum PoseFormat: "pose format", "pose formats" {
        /// Camera-to-world, row-major: 16 numbers (4×4) or 12 (the top 3×4 rows).
        Matrix = "matrix",
        /// TUM RGB-D: `timestamp tx ty tz qx qy qz qw`, camera-to-world.
        Tum = "tum",
    }

    /// A named point of an object model (`grasp` targets; don_sim::keypoints has them exactly); [`Keypoint::class`] says whose.
    pub enum Keypoint: "keypoint", "keypoints" {
        /// Caterpillar: the back end of the last segment.
        Tail = "tail",
        /// Caterpillar: the tip of the nose.
        Head = "head",
        /// Caterpillar: the ball on its right antenna (breaks the symmetry).
        RightEar = "right_ear",
        /// Shoe: the back of the heel.
        Heel = "heel",
        /// Shoe: the front of the toe.
        Toe = "toe",
        /// Mug: the outermost point of the handle.
        Handle = "handle",
        /// Mug: the rim opposite the handle.
        Rim = "rim",
        /// Hat: the brim's edge in front.
        Brim = "brim",
        /// Hat: the top of the crown.
        Crown = "crown",
    }

    /// Which held-out pairs `evaluate` compares.
    pub enum EvalMode: "mode", "modes" {
        /// Two views of one scene.
        WithinScene = "within_scene",
        /// Two scenes of the object (other configurations, deformations): the paper's headline.
        AcrossScene = "across_scene",
        /// Named keypoints (tail, heel, …) clicked in one scene and looked up in another scene of the object or another instance of its class, seen and unseen objects apart.
        Keypoints = "keypoints",
    }

    /// How `grasp` makes one target point of the views' descriptor matches.
    pub enum MatchFusion: "match fusion", "match fusions" {
        /// The best match of any view, back-projected (the authors': Appendix C).
        BestView = "best_view",
        /// The point of the views' fused cloud whose descriptors, in every view that sees it, are nearest the target on average.
        ViewsAgree = "views_agree",
    }

    /// What `grasp` does once each method has its point in the pre-set views.
    pub enum SecondLook: "second look", "second looks" {
        /// Nothing: plan in the pre-set views' cloud (grasp v10 and before).
        None = "none",
        /// Record the same views aimed at the point and plan in the cloud of all views; the point stays.
        Cloud = "cloud",
        /// As cloud, and the descriptor's point is matched again over all views.
        Rematch = "rematch",
    }

    /// The ways `grasp` picks the point each trial grasps, in the rows' order.
    pub enum GraspMethod: "grasp method", "grasp methods" {
        /// The best descriptor match of the clicked keypoint (not found when no view has one under the threshold).
        Descriptor = "descriptor",
        /// The true point: what the grasping machinery alone achieves.
        Oracle = "oracle",
        /// A random point on the object: what descriptors must beat.
        Random = "random",
    }

    /// How the loss forms L_non-matches of the masked and background non-matches.
    pub enum NonMatchCombine: "non-match combination", "non-match combinations" {
        /// One eq. 2/5 over their union (the authors' `get_within_scene_loss`).
        Pooled = "pooled",
        /// Each set normalised by its own count, the two terms added.
        Separate = "separate",
    }

    /// The two sets of within-scene non-matches (pixel B on the object, or off it).
    pub enum NonMatchRegion: "non-match region", "non-match regions" {
        /// On the object in B (margin `M_masked`).
        Masked = "masked",
        /// Off the object in B (margin `M_background`).
        Background = "background",
    }

    /// The named training procedures (REFERENCE.md); [`Preset::settings`] says what each sets.
    pub enum Preset: "preset", "presets" {
        StandardSo = "standard-SO",
        NoHardNeg = "no-hard-neg",
        NoMasking = "no-masking",
        Schmidt = "Schmidt",
        WithoutDr = "without-DR",
        Specific = "specific",
        Consistent = "consistent",
    }
}

impl Comparison {
    /// Whether the type's pairs carry true matches (two views of one
    /// scene's geometry: matches plus masked and background non-matches);
    /// the others carry only non-matches between the two masks.
    pub fn has_matches(self) -> bool {
        match self {
            Comparison::SingleObjectWithinScene
            | Comparison::MultiObjectWithinScene
            | Comparison::SyntheticMultiObject => true,
            Comparison::SingleObjectAcrossScene | Comparison::DifferentObject => false,
        }
    }

    /// What a dataset needs for the type to have pairs (for errors).
    pub fn needs(self) -> &'static str {
        match self {
            Comparison::SingleObjectWithinScene => {
                "a single-object scene with frames whose poses differ enough"
            }
            Comparison::MultiObjectWithinScene => "a scene with several objects",
            Comparison::SingleObjectAcrossScene => "two single-object scenes of the same object",
            Comparison::DifferentObject => "single-object scenes of different objects",
            Comparison::SyntheticMultiObject => {
                "two single-object scenes with frames whose poses differ enough"
            }
        }
    }
}

impl Object {
    pub fn class(self) -> ObjectClass {
        use Object::*;
        match self {
            Caterpillar => ObjectClass::Caterpillar,
            CerealBox => ObjectClass::Box,
            PlainBlock => ObjectClass::Lowtex,
            Hat0 | Hat1 | Hat2 | Hat3 | Hat4 | Hat5 => ObjectClass::Hat,
            Mug0 | Mug1 | Mug2 | Mug3 | Mug4 | Mug5 => ObjectClass::Mug,
            Shoe0 | Shoe1 | Shoe2 | Shoe3 | Shoe4 | Shoe5 => ObjectClass::Shoe,
        }
    }
}

impl Keypoint {
    /// The class whose objects have it (every instance of the class has it).
    pub fn class(self) -> ObjectClass {
        match self {
            Keypoint::Tail | Keypoint::Head | Keypoint::RightEar => ObjectClass::Caterpillar,
            Keypoint::Heel | Keypoint::Toe => ObjectClass::Shoe,
            Keypoint::Handle | Keypoint::Rim => ObjectClass::Mug,
            Keypoint::Brim | Keypoint::Crown => ObjectClass::Hat,
        }
    }
}

impl ObjectClass {
    /// Its objects' named keypoints, in the order the docs list them (none for the box and the block).
    pub fn keypoints(self) -> Vec<Keypoint> {
        Keypoint::ALL.iter().copied().filter(|k| k.class() == self).collect()
    }
}

impl Backbone {
    /// The output strides it can be built with (the ResNets are dilated to
    /// one of them; the small FCN has stride 8).
    pub fn output_strides(self) -> &'static [u64] {
        match self {
            Backbone::Resnet34 | Backbone::Resnet18 => &[8, 16, 32],
            Backbone::Small => &[8],
            Backbone::Unet | Backbone::UnetContext => &[2],
        }
    }
}

/// What a [`Preset`] sets; explicit train params win over it.
#[derive(Debug, Clone, PartialEq)]
pub struct PresetSettings {
    /// Divide the non-match loss by the hard negatives (eq. 5).
    pub hard_negative_scaling: bool,
    /// Background domain randomisation.
    pub domain_randomization: bool,
    /// The pools' matches must be drawn over the whole image (the no-masking ablation).
    pub needs_unmasked_matches: bool,
    /// The comparison mixture; `None`: the sample stage's.
    pub mixture: Option<BTreeMap<Comparison, f64>>,
}

impl Preset {
    pub fn settings(self) -> PresetSettings {
        let set =
            |hard_negative_scaling, domain_randomization, needs_unmasked_matches| PresetSettings {
                hard_negative_scaling,
                domain_randomization,
                needs_unmasked_matches,
                mixture: None,
            };
        match self {
            Preset::StandardSo => set(true, true, false),
            Preset::NoHardNeg => set(false, true, false),
            Preset::NoMasking => set(true, true, true),
            Preset::Schmidt => set(false, false, true),
            Preset::WithoutDr => set(true, false, false),
            // The authors' code: 0.25 different-object, 0.75 within-scene.
            Preset::Specific => PresetSettings {
                mixture: Some(BTreeMap::from([
                    (Comparison::SingleObjectWithinScene, 0.75),
                    (Comparison::DifferentObject, 0.25),
                ])),
                ..set(true, true, false)
            },
            Preset::Consistent => PresetSettings {
                mixture: Some(BTreeMap::from([(Comparison::SingleObjectWithinScene, 1.0)])),
                ..set(true, true, false)
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_word_reads_and_writes_as_its_name() {
        assert_eq!(
            serde_json::to_string(&Comparison::DifferentObject).unwrap(),
            "\"different_object\""
        );
        assert_eq!(serde_json::from_str::<Preset>("\"standard-SO\"").unwrap(), Preset::StandardSo);
        assert_eq!("mug_3".parse::<Object>().unwrap(), Object::Mug3);
    }

    #[test]
    fn an_unknown_name_is_named_with_the_closest_and_all_names() {
        let e = serde_json::from_str::<Backbone>("\"resnet43\"").unwrap_err().to_string();
        assert!(e.starts_with("unknown backbone `resnet43` (did you mean `resnet34`?); the backbones are: resnet34, resnet18, small"), "{e}");
        let e = "standard".parse::<Preset>().unwrap_err();
        assert_eq!(e.closest, Some("standard-SO"));
    }

    #[test]
    fn a_map_keyed_by_words_serialises_as_one_keyed_by_their_names() {
        // BTreeMap<String, _> sorts by name; words must sort the same way.
        let words: BTreeMap<Comparison, u32> =
            Comparison::ALL.iter().enumerate().map(|(i, &c)| (c, i as u32)).collect();
        let strings: BTreeMap<String, u32> = Comparison::ALL
            .iter()
            .enumerate()
            .map(|(i, c)| (c.name().to_string(), i as u32))
            .collect();
        assert_eq!(
            serde_json::to_string(&words).unwrap(),
            serde_json::to_string(&strings).unwrap()
        );
        let back: BTreeMap<Comparison, u32> =
            serde_json::from_str(&serde_json::to_string(&strings).unwrap()).unwrap();
        assert_eq!(back, words);
    }

    #[test]
    fn the_library_has_six_instances_of_each_household_class() {
        for class in [ObjectClass::Mug, ObjectClass::Shoe, ObjectClass::Hat] {
            let names: Vec<&str> =
                Object::ALL.iter().filter(|o| o.class() == class).map(|o| o.name()).collect();
            assert_eq!(names, (0..6).map(|i| format!("{class}_{i}")).collect::<Vec<_>>());
        }
        assert_eq!(Object::PlainBlock.class(), ObjectClass::Lowtex);
    }

    #[test]
    fn each_household_class_and_the_caterpillar_name_their_keypoints() {
        assert_eq!(
            ObjectClass::Caterpillar.keypoints(),
            [Keypoint::Tail, Keypoint::Head, Keypoint::RightEar]
        );
        assert_eq!(ObjectClass::Mug.keypoints(), [Keypoint::Handle, Keypoint::Rim]);
        assert!(
            ObjectClass::Box.keypoints().is_empty() && ObjectClass::Lowtex.keypoints().is_empty()
        );
    }

    #[test]
    fn within_scene_types_have_matches_and_the_others_do_not() {
        let with: Vec<&str> =
            Comparison::ALL.iter().filter(|c| c.has_matches()).map(|c| c.name()).collect();
        assert_eq!(
            with,
            ["single_object_within_scene", "multi_object_within_scene", "synthetic_multi_object"]
        );
    }

    #[test]
    fn presets_set_what_reference_md_says() {
        let s = Preset::Schmidt.settings();
        assert!(!s.hard_negative_scaling && !s.domain_randomization && s.needs_unmasked_matches);
        assert_eq!(
            Preset::Specific.settings().mixture.unwrap()[&Comparison::DifferentObject],
            0.25
        );
        assert!(Preset::StandardSo.settings().mixture.is_none());
    }
}
