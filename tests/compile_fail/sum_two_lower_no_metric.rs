gr::constraint! {
    pub struct Kern;
    fields { K, A_ij (symmetric), S_i, V^i }
    X = S_i S_i;
}

fn main() {}
