//! `don view FILE [--port N]`: the local web page (see `crate::view`).

use super::App;
use crate::error::Result;
use std::io::Write;
use std::path::Path;

pub fn view(app: &App, file: &Path, port: u16) -> Result<()> {
    // Validate before serving: a bad declaration is exit 2 here, not a broken page.
    app.load(file)?;
    let viewer = crate::view::Viewer {
        file: file.to_path_buf(),
        registry: app.registry.clone(),
        cache: app.cache()?,
        token: crate::view::new_token(),
    };
    crate::view::serve(viewer, port, |url| {
        println!("{url}");
        let _ = std::io::stdout().flush();
        if !app.quiet {
            eprintln!(
                "serving {} on 127.0.0.1 only; the URL's token keeps other users out. Ctrl-C ends it.",
                file.display()
            );
        }
    })
}
