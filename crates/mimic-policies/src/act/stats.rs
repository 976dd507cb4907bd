//! Normalization statistics shared by the ACT policy, its training and the LeRobot import and
//! export: per-feature mean/std and the ImageNet channel statistics of the pretrained backbones.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// ImageNet channel means (torchvision's pretrained ResNets).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Mean and standard deviation of one feature.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureStats {
    /// Per-dimension mean.
    pub mean: Vec<f32>,
    /// Per-dimension standard deviation.
    pub std: Vec<f32>,
}

/// Mean/std statistics by feature name (`observation.state`, `action`, ...).
pub type NormStats = BTreeMap<String, FeatureStats>;
