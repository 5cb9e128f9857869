//! `nimbus plugins`: every registered plug-in, its kind, parameters with defaults and ranges,
//! and one line of doc.

use nimbus_core::{PluginKind, Result};
use nimbus_registry::Registry;

#[derive(clap::Args)]
pub struct Args {
    /// Only plug-ins of this kind (rule, kernel, phase, light, renderer).
    #[arg(long)]
    kind: Option<String>,
}

pub fn run(args: Args) -> Result<()> {
    let reg = Registry::builtin();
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
        let infos: Vec<_> = reg.all().into_iter().filter(|i| i.kind == kind).collect();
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
