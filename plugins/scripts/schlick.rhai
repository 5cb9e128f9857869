// A script phase-function plug-in: Schlick's rational approximation of Henyey-Greenstein,
// p(θ) = (1 − k²) / (4π (1 − k cos θ)²). Listed by `nimbus plugins` and selected like a native
// one: phase("schlick", #{ k: 0.6 }). Tabulated once over cos θ when created.
plugin(#{
    kind: "phase",
    name: "schlick",
    doc: "Schlick's approximation of Henyey-Greenstein (script plug-in)",
    params: #{
        k: #{ "default": 0.5, min: -0.99, max: 0.99, doc: "asymmetry, close to HG's g" },
    },
});

fn phase(cos, p) {
    let k = p.k;
    let d = 1.0 - k * cos;
    (1.0 - k * k) / (4.0 * PI() * d * d)
}
