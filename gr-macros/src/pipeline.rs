//! The stages in order: [`front_end`] (parse, check, expand) and [`generate`] (then the
//! adjoint and the emission).

use proc_macro2::TokenStream;
use syn::{Error, Result};

use crate::adjoint::{adjoint, plain_seeds, quadratic_seeds};
use crate::ast::KernelDef;
use crate::dag::N;
use crate::emit;
use crate::expand::{expand, Expansion};
use crate::parse::parse_kernel;

/// Parses a `constraint!` invocation, checks it and expands it into the scalar DAG.
pub fn front_end(input: TokenStream) -> Result<(KernelDef, Expansion)> {
    let def = parse_kernel(input)?;
    let expansion = expand(&def)?;
    Ok((def, expansion))
}

/// Generates the kernel type and its `PointKernel` impl from the macro input, and writes
/// it to `$GR_KERNEL_DUMP_DIR/<Name>.rs` when that variable is set.
pub fn generate(input: TokenStream) -> Result<TokenStream> {
    let (def, mut expansion) = front_end(input)?;
    let (nu, nd1, nd2) = (
        expansion.ex.fields.iter().map(|f| f.n_comps()).sum(),
        expansion.ex.d1_slots.len(),
        expansion.ex.d2_slots.len(),
    );
    let out_nodes: Vec<N> = expansion.outputs.iter().map(|o| o.1).collect();
    let dag = &mut expansion.ex.dag;
    // The shaders' adjoint takes the output cotangents as given; the Rust one also has the
    // quadratic seeds (a loss of the outputs in the same pass as their values).
    let plain = plain_seeds(dag, out_nodes.len());
    let wgsl_roots = adjoint(dag, &out_nodes, &plain, nu, nd1, nd2);
    let seeds = quadratic_seeds(dag, &out_nodes);
    let roots = adjoint(dag, &out_nodes, &seeds, nu, nd1, nd2);
    let zero = dag.c(0.0);
    let code = emit::rust::kernel(&def, &expansion, &roots, &wgsl_roots, zero);
    if let Ok(dir) = std::env::var("GR_KERNEL_DUMP_DIR") {
        let path = std::path::Path::new(&dir).join(format!("{}.rs", def.name));
        if let Err(e) =
            std::fs::create_dir_all(&dir).and_then(|_| std::fs::write(&path, code.to_string()))
        {
            return Err(Error::new(
                def.name.span(),
                format!("GR_KERNEL_DUMP_DIR: cannot write {}: {e}", path.display()),
            ));
        }
    }
    Ok(code)
}
