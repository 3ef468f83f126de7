gr::constraint! {
    pub struct Kern;
    fields { K }
    params { eps_r }
    X = eps_r K;
}

fn main() {}
