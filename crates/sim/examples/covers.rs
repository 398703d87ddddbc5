//! The table-cover catalogue as one picture, for people: `cargo run -p don-sim --example covers
//! -- OUT.png`. A 10 × 6 grid of 96-px tiles in catalogue order (row-major); a tile's frame is
//! green for a training cover, red for a held-out one.
use don_sim::variation::{COVERS, Cover, Split};

fn main() -> anyhow::Result<()> {
    let out = std::env::args().nth(1).unwrap_or_else(|| "/tmp/don-covers.png".into());
    let (tile, pad, cols) = (96usize, 4usize, 10usize);
    let rows = COVERS.div_ceil(cols);
    let (w, h) = (cols * (tile + pad) + pad, rows * (tile + pad) + pad);
    let mut img = vec![40u8; w * h * 3];
    for k in 0..COVERS {
        let tex = Cover::catalogue(k).image();
        let (ox, oy) = (pad + (k % cols) * (tile + pad), pad + (k / cols) * (tile + pad));
        let frame: [u8; 3] =
            if Split::of_entry(k) == Split::Heldout { [220, 40, 40] } else { [40, 200, 60] };
        for y in 0..tile {
            for x in 0..tile {
                let edge = x < 3 || y < 3 || x >= tile - 3 || y >= tile - 3;
                let (sx, sy) = (x * tex.width as usize / tile, y * tex.height as usize / tile);
                let src = tex.get(sx as u32, sy as u32);
                let d = ((oy + y) * w + ox + x) * 3;
                img[d..d + 3].copy_from_slice(if edge { &frame } else { &src });
            }
        }
    }
    don_sim::output::write_rgb8(std::path::Path::new(&out), w as u32, h as u32, &img)?;
    println!("{out}");
    Ok(())
}
