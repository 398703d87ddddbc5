//! Synthetic multi-object scenes (paper §3.3 iii, Fig. 1f): the masked
//! object of one single-object pair (the overlay) is pasted, at the same
//! pixels, over the images of another pair (the base). Base matches whose
//! pixel in A or in B is now covered by the overlay are occluded and
//! dropped; overlay matches are kept where both ends lie on the pasted
//! object (the overlay is on top, but a match landing off mask B would show
//! the base image there).

use crate::correspond::Match;
use don_geometry::image::MaskImage;

/// Whether pixel `index` is covered by the overlay.
#[inline]
fn covered(mask: &MaskImage, index: u32) -> bool {
    mask.data[index as usize] > 0
}

/// The matches of the layered pair: the base matches not occluded by the
/// overlay (neither end under its mask in that image), then the overlay
/// matches with both ends on the overlay. Returns them and how many came
/// from the base.
pub fn layer_matches(
    base: &[Match],
    overlay: &[Match],
    overlay_mask_a: &MaskImage,
    overlay_mask_b: &MaskImage,
) -> (Vec<Match>, usize) {
    let mut out: Vec<Match> = base
        .iter()
        .copied()
        .filter(|m| !covered(overlay_mask_a, m.a) && !covered(overlay_mask_b, m.b))
        .collect();
    let from_base = out.len();
    out.extend(
        overlay
            .iter()
            .copied()
            .filter(|m| covered(overlay_mask_a, m.a) && covered(overlay_mask_b, m.b)),
    );
    (out, from_base)
}

/// Pastes `overlay`'s pixels where `overlay_mask` is set over `base` (any
/// per-pixel value: RGB triples, depth, ids).
pub fn paste<T: Copy>(base: &mut [T], overlay: &[T], overlay_mask: &MaskImage) {
    assert!(
        base.len() == overlay.len() && base.len() == overlay_mask.data.len(),
        "layered images differ in size"
    );
    for ((b, o), m) in base.iter_mut().zip(overlay).zip(&overlay_mask.data) {
        if *m > 0 {
            *b = *o;
        }
    }
}

/// The object mask of the layered image: the base's ids where the overlay
/// does not cover, the overlay's ids shifted past the base's elsewhere (one
/// id per object, as mask images have).
pub fn layer_masks(base: &MaskImage, overlay: &MaskImage) -> MaskImage {
    let shift = base.data.iter().copied().max().unwrap_or(0);
    let mut out = base.clone();
    for (o, &m) in out.data.iter_mut().zip(&overlay.data) {
        if m > 0 {
            *o = m.saturating_add(shift);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use don_geometry::image::Image;

    /// 4×3 images; the overlay covers pixels listed.
    fn mask(on: &[u32]) -> MaskImage {
        let mut m = Image::filled(4, 3, 0u16);
        for &i in on {
            m.data[i as usize] = 1;
        }
        m
    }

    #[test]
    fn drops_exactly_the_base_matches_the_overlay_covers() {
        // Overlay covers pixels 1, 2 in A and 5, 6 in B.
        let (ma, mb) = (mask(&[1, 2]), mask(&[5, 6]));
        let base = [
            Match { a: 0, b: 4 },   // visible in both: kept
            Match { a: 1, b: 7 },   // covered in A: dropped
            Match { a: 3, b: 6 },   // covered in B: dropped
            Match { a: 2, b: 5 },   // covered in both: dropped
            Match { a: 11, b: 10 }, // kept
        ];
        let overlay = [
            Match { a: 1, b: 5 }, // both on the overlay: kept
            Match { a: 2, b: 9 }, // lands off the overlay in B: dropped
        ];
        let (m, from_base) = layer_matches(&base, &overlay, &ma, &mb);
        assert_eq!(m, vec![Match { a: 0, b: 4 }, Match { a: 11, b: 10 }, Match { a: 1, b: 5 }]);
        assert_eq!(from_base, 2);
    }

    #[test]
    fn pasting_and_masks_layer_the_overlay_on_top() {
        let om = mask(&[0, 5]);
        let mut img: Vec<u8> = (0..12).collect();
        paste(&mut img, &[100u8; 12], &om);
        assert_eq!(img, [100, 1, 2, 3, 4, 100, 6, 7, 8, 9, 10, 11]);
        let mut base = Image::filled(4, 3, 0u16);
        base.data[0] = 1;
        base.data[1] = 1;
        let l = layer_masks(&base, &om);
        assert_eq!(l.data, [2, 1, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0]);
    }
}
