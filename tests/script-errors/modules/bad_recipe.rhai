// A recipe module with a mistake: the error points here, not at the importing script.
fn dusk() {
    sun(#{
        elevation: 5.0,
        irradiance: -2,
    });
}
