gr::constraint! {
    pub struct Kern;
    fields { K, A_ij (symmetric), S_i, V^i }
    X = V^i V^i;
}

fn main() {}
