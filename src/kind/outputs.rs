//! What a kind writes that other parts of `don` read, declared on the kind
//! (`KindDef::with_outputs`, `KindDef::compared_as`), so the CLI, the viewer
//! and a suite ask the kind what its artifact holds instead of matching its
//! name or guessing from file names.

use don_dataset::scene::names;

/// A file or folder of an artifact that a reader outside the kind relies on.
/// Its path is relative to the artifact (per scene: to `scenes/NNNNNN/`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// Scene folders, `scenes/NNNNNN/` (docs/scene-format.md): collect's and import's.
    Scenes,
    /// Per scene, the reconstruction's depth rendered at each frame: fuse's.
    RenderedDepth,
    /// Per scene, the reconstruction's mesh: fuse's.
    Mesh,
    /// Per scene, object masks: mask's.
    Masks,
    /// Training rows, one a step: the viewer's curves.
    Steps,
    /// Descriptor images of frames (float16) and their index: describe's, the viewer's explorer.
    Descriptors,
    /// Descriptors of a few frames as pictures: train's.
    DescriptorPictures,
    /// Sample's matches, one file per pair.
    Matches,
    /// Contact sheets, one picture per log or trial.
    Sheets,
    /// A JSON summary of the run, shown as a table (per mode, per method, per scene).
    Summary,
    /// Evaluate's curves of each mode (the model's and chance's): a suite's figures.
    Curves,
}

impl Output {
    /// Where it lies: in the artifact, or for the per-scene outputs in each scene folder.
    pub const fn path(self) -> &'static str {
        match self {
            Output::Scenes => names::SCENES,
            Output::RenderedDepth => names::RENDERED_IMAGES,
            Output::Mesh => "mesh.ply",
            Output::Masks => names::IMAGE_MASKS,
            Output::Steps => "steps.csv",
            Output::Descriptors => "descriptors/index.json",
            Output::DescriptorPictures => "descriptors",
            Output::Matches => "matches",
            Output::Sheets => "sheets",
            Output::Summary => "summary.json",
            Output::Curves => "cdf.json",
        }
    }

    /// Whether its path is inside each scene folder rather than the artifact.
    pub const fn per_scene(self) -> bool {
        match self {
            Output::RenderedDepth | Output::Mesh | Output::Masks => true,
            Output::Scenes
            | Output::Steps
            | Output::Descriptors
            | Output::DescriptorPictures
            | Output::Matches
            | Output::Sheets
            | Output::Summary
            | Output::Curves => false,
        }
    }

    /// The folder holding one picture per frame (or trial) it is, if it is one: the
    /// viewer shows the first of each kind and links the rest. A scene's RGB and
    /// depth lie in its `images/`.
    pub const fn frame_folder(self) -> Option<&'static str> {
        match self {
            Output::Scenes => Some(names::IMAGES),
            Output::Descriptors => Some(Output::DescriptorPictures.path()),
            Output::RenderedDepth
            | Output::Masks
            | Output::DescriptorPictures
            | Output::Matches
            | Output::Sheets => Some(self.path()),
            Output::Mesh | Output::Steps | Output::Summary | Output::Curves => None,
        }
    }
}

/// How a suite compares the artifacts of a kind across its variants
/// (`don suite`'s figures and summary.md, `don view`'s comparison).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SuiteComparison {
    /// Correspondence accuracy: each variant's curves and summary (`don_eval::suite`).
    Matches,
    /// Grasp success per method (`don_eval::grasp`).
    Grasps,
}

impl SuiteComparison {
    /// The output a variant's artifact must hold to be compared.
    pub const fn reads(self) -> Output {
        match self {
            SuiteComparison::Matches => Output::Curves,
            SuiteComparison::Grasps => Output::Summary,
        }
    }
}

/// The few lines a stage may leave for people, printed by `don run` and shown by `don view`.
pub const HEADLINE: &str = "headline.txt";

/// A kind's quality report against ground truth (`KindDef::with_report`), written by the worker.
pub const REPORT: &str = "report.json";
