gr::constraint! {
    pub struct Kern;
    fields { K, A_ij (symmetric), S_i, V^i }
    X_i = V_i;
}

fn main() {}
