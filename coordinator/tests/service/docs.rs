//! `docs/api.md` documents every route the router serves: each `METHOD PATH` of
//! `http/mod.rs` appears in the document as `` `METHOD PATH` ``.

#[test]
fn every_route_is_documented() {
    let router = include_str!("../../src/http/mod.rs");
    let doc = include_str!("../../../docs/api.md");
    let mut routes = Vec::new();
    for line in router.lines() {
        let Some(rest) = line.trim().strip_prefix(".route(\"") else {
            continue;
        };
        let (path, handlers) = rest.split_once('"').expect("a quoted path");
        for method in ["get", "post", "put", "delete", "patch"] {
            // `get(` at the start of the handlers or after a `.`
            if handlers.contains(&format!(" {method}("))
                || handlers.contains(&format!(".{method}("))
            {
                routes.push(format!("{} {path}", method.to_uppercase()));
            }
        }
    }
    assert!(routes.len() >= 12, "too few routes parsed: {routes:?}");
    let missing: Vec<&String> = routes
        .iter()
        .filter(|r| !doc.contains(&format!("`{r}`")) && !doc.contains(&format!("`{r}?")))
        .collect();
    assert!(
        missing.is_empty(),
        "routes missing from docs/api.md: {missing:?}"
    );
}
