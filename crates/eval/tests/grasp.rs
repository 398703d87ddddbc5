//! The grasp success rule and the per-method summary on hand-made trial rows, against rates
//! counted by hand.

use don_eval::grasp::{TrialScore, Verdict, summarize, verdict};

const ON_TARGET_M: f64 = 0.02;

#[test]
fn held_off_target_or_dropped_on_target_is_no_success() {
    assert_eq!(verdict(true, 0.005, ON_TARGET_M), Verdict { on_target: true, success: true });
    assert_eq!(
        verdict(true, 0.02, ON_TARGET_M),
        Verdict { on_target: true, success: true },
        "at the distance itself"
    );
    // held, but by the other end of the object
    assert_eq!(verdict(true, 0.05, ON_TARGET_M), Verdict { on_target: false, success: false });
    // closed on the point, then dropped in the lift
    assert_eq!(verdict(false, 0.004, ON_TARGET_M), Verdict { on_target: true, success: false });
    // no contact at all (NaN) is never on target, held or not
    assert_eq!(verdict(true, f64::NAN, ON_TARGET_M), Verdict { on_target: false, success: false });
    assert_eq!(verdict(false, f64::NAN, ON_TARGET_M), Verdict { on_target: false, success: false });
}

#[test]
fn the_summary_counts_the_rule_per_method() {
    // (method, found, planned, held, contact distance, error of the point)
    let trials: [(&str, bool, bool, bool, f64, f64); 7] = [
        ("descriptor", true, true, true, 0.005, 0.01), // success
        ("descriptor", true, true, true, 0.05, 0.03),  // held off target
        ("descriptor", true, true, false, 0.004, 0.02), // on target, dropped
        ("descriptor", false, false, false, f64::NAN, f64::NAN), // no match
        ("oracle", true, true, true, 0.001, 0.0),
        ("oracle", true, true, true, 0.012, 0.0),
        ("random", true, true, false, f64::NAN, 0.07), // closed on nothing
    ];
    let rows: Vec<TrialScore<'_>> = trials
        .iter()
        .map(|&(method, found, planned, held, near, error_m)| {
            let v = verdict(held, near, ON_TARGET_M);
            TrialScore {
                method,
                found,
                planned,
                held,
                on_target: v.on_target,
                success: v.success,
                error_m,
            }
        })
        .collect();
    let s = summarize(&["descriptor", "oracle", "random", "none"], &rows);
    let d = &s[0];
    assert_eq!((d.method.as_str(), d.trials), ("descriptor", 4));
    assert_eq!(
        (d.success_rate, d.found_rate, d.planned_rate, d.held_rate, d.on_target_rate),
        (0.25, 0.75, 0.75, 0.5, 0.5)
    );
    assert_eq!(
        d.median_error_m, 0.02,
        "median of 1, 2 and 3 cm; the trial without a point left out"
    );
    assert_eq!(
        (s[1].trials, s[1].success_rate, s[1].on_target_rate, s[1].median_error_m),
        (2, 1.0, 1.0, 0.0)
    );
    assert_eq!(
        (s[2].trials, s[2].success_rate, s[2].planned_rate, s[2].held_rate, s[2].on_target_rate),
        (1, 0.0, 1.0, 0.0, 0.0)
    );
    // a method without trials: none, and no rate but 0
    assert_eq!((s[3].trials, s[3].success_rate), (0, 0.0));
    assert!(s[3].median_error_m.is_nan());
}
