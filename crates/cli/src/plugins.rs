//! `nimbus plugins`: every registered plug-in, its kind, parameters with defaults and ranges,
//! and one line of doc.

use nimbus_core::{PluginKind, Result};

#[derive(clap::Args)]
pub struct Args {
    /// Only plug-ins of this kind (rule, kernel, phase, light, renderer).
    #[arg(long)]
    kind: Option<String>,
    /// Extra folder of script plug-ins (also NIMBUS_PLUGIN_PATH; plugins/scripts is always read).
    #[arg(long = "plugin-path", value_name = "DIR")]
    plugin_path: Vec<std::path::PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    // Native plug-ins plus the script plug-ins of the plug-in folders.
    let infos = nimbus_script::registry(&args.plugin_path)?.0.infos();
    let kinds = [
        PluginKind::Rule,
        PluginKind::Kernel,
        PluginKind::Phase,
        PluginKind::LightModel,
        PluginKind::Renderer,
    ];
    if let Some(k) = &args.kind {
        if !kinds.iter().any(|x| x.name() == k) {
            return Err(nimbus_core::Error::new(format!("unknown plug-in kind '{k}'"))
                .with_help("kinds: rule, kernel, phase, light, renderer"));
        }
    }
    for kind in kinds {
        if args.kind.as_deref().is_some_and(|k| k != kind.name()) {
            continue;
        }
        let infos: Vec<_> = infos.iter().filter(|i| i.kind == kind).collect();
        if infos.is_empty() {
            continue;
        }
        println!("{kind}s:");
        for info in infos {
            println!("  {:<20} {}", info.name, info.doc);
            for p in &info.params {
                println!(
                    "      {:<16} = {:<10} {}; {}",
                    p.name,
                    p.default.to_string(),
                    p.kind.describe(),
                    p.doc
                );
            }
        }
        println!();
    }
    Ok(())
}
