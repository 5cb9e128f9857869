// A script rule plug-in: the paper's rules (eqs. 1–3, 7–8) with activation spreading only from
// below and sideways — pure convection, no wind term. Defined as a function of the cell's
// variables and neighbour counts, tabulated once into a truth table and run by the packed kernel.
plugin(#{
    kind: "rule",
    name: "convection",
    doc: "eqs. 1-3 with f_act over ±x, ±y and below (script plug-in)",
    counts: #{
        act: [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, -1]],
        ext: [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, -1]],
    },
    params: #{
        extinction: #{ "default": true, doc: "run the ext wave (eq. 7)" },
    },
});

fn rule(hum, act, cld, ext, n, p) {
    let f_act = n.act > 0;
    let f_ext = p.extinction && n.ext > 0;
    #{
        hum: hum && !act,
        act: !act && hum && f_act,
        cld: !ext && (cld || act),
        ext: !ext && cld && f_ext,
    }
}
