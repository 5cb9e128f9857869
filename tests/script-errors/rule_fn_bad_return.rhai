// expect: line 2: rule_fn must return a map
rule_fn(|hum, act, cld, ext, n| 3);
