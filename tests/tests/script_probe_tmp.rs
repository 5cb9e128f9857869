#[test]
#[ignore]
fn probe_coverage() {
    let path = std::env::var("PROBE").unwrap_or("../scripts/default.rhai".into());
    let c = nimbus_script::compile_file(std::path::Path::new(&path), &Default::default()).unwrap();
    let sim = c.spec.sim().unwrap();
    let mut s = nimbus_scene::sim::Sim::new(sim, c.spec.bbox, c.spec.seed, &c.plugins, None, 0).unwrap();
    let t = std::time::Instant::now();
    for k in 0..=12 {
        s.advance_to(k * 20, |_| {}).unwrap();
        let st = s.state();
        println!("step {} cld {:.4} hum {:.4} act {:.5}", st.step, st.coverage(), st.hum.count_ones() as f64 / st.dims.cells() as f64, st.act.count_ones() as f64 / st.dims.cells() as f64);
    }
    println!("{:?}", t.elapsed());
}
