//! `config.json` is how every trained model says how it was trained: these
//! types must read and write the bytes that the trainer wrote before they
//! moved here, and their defaults must be the paper's (REFERENCE.md).

use don_learn_config::{NetworkConfig, TrainConfig};

/// Two `config.json` files written by the trainer (session 16's quickstart:
/// bf16, four pairs a step, in-plane rotation; and a float32 one-pair model
/// from before `pairs_per_step` existed) read and write back byte for byte.
#[test]
fn trained_models_configs_read_and_write_back_byte_for_byte() {
    for name in ["quickstart-bf16.json", "float32-one-pair.json"] {
        let path = format!("{}/tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"));
        let written = std::fs::read(&path).unwrap();
        let config: TrainConfig = serde_json::from_slice(&written).unwrap();
        let again = serde_json::to_vec_pretty(&config).unwrap();
        assert_eq!(
            String::from_utf8(again).unwrap(),
            String::from_utf8(written).unwrap(),
            "{name}"
        );
    }
}

/// The paper's run as REFERENCE.md states it: ResNet-34 at stride 8, D = 3,
/// the authors' normalisation, margins 0.5, hard-negative scaling, domain
/// randomisation and 180° rotation each half the time, Adam at 1e-4 with
/// weight decay 1e-4 and ×0.9 every 250 steps, 3500 steps of one pair.
#[test]
fn the_paper_run_is_the_papers() {
    let paper = serde_json::to_value(TrainConfig::paper(NetworkConfig::PAPER)).unwrap();
    let expected = serde_json::json!({
        "network": {
            "backbone": { "kind": "resnet34" },
            "descriptor_dim": 3,
            "output_stride": 8,
            "mean": [0.557, 0.374, 0.370],
            "std": [0.243, 0.299, 0.319]
        },
        "loss": {
            "margin_masked": 0.5,
            "margin_background": 0.5,
            "margin_cross_object": 0.5,
            "hard_negative_scaling": true,
            "hard_negative_scaling_cross_object": true,
            "non_match_combine": "pooled"
        },
        "augment": {
            "domain_randomize": true,
            "domain_randomize_probability": 0.5,
            "rotate_180": true,
            "rotate_probability": 0.5,
            "photometric_jitter_ev": 0.0
        },
        "mixture": [{ "comparison": "single_object_within_scene", "weight": 1.0 }],
        "optimizer": {
            "learning_rate": 1e-4,
            "weight_decay": 1e-4,
            "lr_decay_every": 250,
            "lr_decay_gamma": 0.9,
            "beta1": 0.9,
            "beta2": 0.999,
            "eps": 1e-8
        },
        "steps": 3500,
        "seed": 0,
        "device": "auto",
        "checkpoint_every": 250,
        "pretrained": null
    });
    assert_eq!(paper, expected);
}
