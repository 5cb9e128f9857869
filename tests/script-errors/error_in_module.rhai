// expect-file: modules/bad_recipe.rhai
// expect: line 3: sun irradiance = -2 is out of range
import "modules/bad_recipe" as r;
r::dusk();
